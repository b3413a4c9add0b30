"""Declared record types: one msgspec type per file format, shared by its writer and its reader.

A `Schema` pairs a file's name (for messages) with the msgspec type of its content. Reading
parses strict JSON (no NaN or Infinity, no duplicate keys: Python's json keeps the last of two
silently) and then decodes it into the declared type, whose fields carry their types, ranges
and required keys; writing checks the object against the same type before a byte is written.
"""

from __future__ import annotations

import difflib
import json
import os
import re
from pathlib import Path
from typing import Annotated, Any, Generic, TypeVar

import msgspec

from .errors import SogtError
from .fileio import MAX_JSON_BYTES, json_bytes, parse_json, read_text, write_bytes

T = TypeVar("T")

# Bounds that every number sogt reads lies within; they refuse inf, NaN and overflowing
# integers in one place (a pose of 1e300 mm is as wrong as one of inf).
BIG = 1e12
Finite = Annotated[float, msgspec.Meta(ge=-BIG, le=BIG)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=BIG)]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=BIG)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Count = Annotated[int, msgspec.Meta(ge=0, le=1 << 62)]
Whole = Annotated[int, msgspec.Meta(ge=-(1 << 62), le=1 << 62)]
Id = Count  # image, scene, object and instance ids: BOP's keys are their decimal strings


def numbers(n: int, of=Finite):
    """The type of a JSON list of exactly n numbers of type `of`."""
    return Annotated[list[of], msgspec.Meta(min_length=n, max_length=n)]



class Record(msgspec.Struct, forbid_unknown_fields=True):
    """Base of sogt's own records: an unknown key is a typo or another tool's file, refused."""


class OpenRecord(msgspec.Struct):
    """Base of records of open formats (BOP's): keys sogt does not use are allowed and ignored."""


_LOCATION = re.compile(r" - at `(.*)`$")
_TOKEN = re.compile(r"\[(\d+|\.\.\.)\]|\.(\w+)")
# msgspec's words for JSON's types, as a user of the files reads them.
_WORDS = (("`int | null`", "a whole number"), ("`float | null`", "a number"), ("`array`", "a list"),
          ("`object`", "a JSON object"), ("`float`", "a number"), ("`int`", "a whole number"), ("`str`", "a string"),
          ("`bool`", "true or false"), ("`null`", "null"), ("Expected", "expected"),
          ("Object missing required field", "lacks"), ("Object contains unknown field", "has an unknown key"),
          ("Number out of range", "out of range"), ("Invalid enum value", "an unknown value"))


def _words(text: str) -> str:
    for a, b in _WORDS:
        text = text.replace(a, b)
    for bound in (f"a number >= {-BIG}", f"a number <= {BIG}"):  # Finite's bounds: inf, NaN, 1e300
        text = text.replace(bound, f"a finite number (at most {BIG:.0e} in size)")
    return text.replace("`", "")


def _place(path: str, names: tuple[str, ...], key: str | None) -> str:
    """msgspec's `$[...][0].obj_id` as 'image 3 gt 0 obj_id', naming map keys and list
    indices by `names` in turn ('image', 'gt'); fields past them as room.tile_size[0]."""
    out, last, level = "", None, 0
    for index, field in _TOKEN.findall(path):
        if field:
            out += {None: "", "named": " "}.get(last, ".") + field
            last = "field"
            continue
        index = key if index == "..." and key is not None else index
        if level < len(names):
            out += (" " if out else "") + f"{names[level]} {index}"
            last = "named"
        else:
            out += f"[{index}]"
            last = "index"
        level += 1
    return out


def _message(exc: msgspec.ValidationError, where: str, names: tuple[str, ...] = (), key: str | None = None) -> str:
    text = str(exc)
    m = _LOCATION.search(text)
    if m:
        text, path = text[:m.start()], m.group(1)
        if path.startswith("key` in `"):
            place = _place(path[len("key` in `"):], names, key)
            label = names[0] if names else "key"
            which = f"the key {key!r}" if key is not None else f"a key ({_words(text)})"
            return f"{where}{' ' + place if place else ''}: {which} is not a valid {label} id"[:400]
        place = _place(path, names, key)
        if place:
            where = f"{where} {place}"
    return f"{where}: {_words(text)}"[:400]


def suggest(name: str, known) -> str:
    """'; did you mean X?' for the known name nearest to `name`, or ''."""
    near = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f"; did you mean {near[0]}?" if near else ""


class Schema(Generic[T]):
    """A file format's declared content: `what` names it in messages, `type` is its msgspec
    type (a Struct, or a dict or list of them)."""

    def __init__(self, what: str, type_, names: tuple[str, ...] = (), most_bytes: int = MAX_JSON_BYTES):
        self.what, self.type, self.names, self.most_bytes = what, type_, names, most_bytes
        self._decoder = msgspec.json.Decoder(type_)

    def decode(self, data: bytes | str, where: str, plain: bool = False) -> T:
        """The typed record of JSON text (with plain, the same content checked but as parsed:
        dicts and lists); SogtError naming `where` and the offending field."""
        builtins = parse_json(data, where)  # duplicates, NaN; then the declared types
        try:
            record = self._decoder.decode(data)
        except msgspec.ValidationError as exc:
            raise SogtError(self._located(exc, builtins, where)) from None
        except msgspec.DecodeError as exc:
            raise SogtError(f"malformed JSON in {where}: {exc}") from None
        return builtins if plain else record

    def convert(self, obj: Any, where: str) -> T:
        """The typed record of an object that came from TOML or Python; SogtError as decode."""
        try:
            return msgspec.convert(obj, self.type)
        except msgspec.ValidationError as exc:
            raise SogtError(_message(exc, where, self.names)) from None
        except (SystemError, OverflowError):  # msgspec 0.19 fails so on an int too big for a float
            raise SogtError(f"{where}: a number is out of range") from None

    def _located(self, exc: msgspec.ValidationError, builtins: Any, where: str) -> str:
        """The message of a failure, naming the map key it is under (BOP's files are maps of
        image ids, and msgspec writes a key in its paths as `$[...]`)."""
        if isinstance(builtins, dict) and ("$[...]" in str(exc) or "`key` in `$`" in str(exc)):
            for key, value in builtins.items():
                try:
                    self._decoder.decode(json.dumps({key: value}))
                except msgspec.ValidationError as inner:
                    return _message(inner, where, self.names, key)
                except (msgspec.DecodeError, ValueError, TypeError):
                    return _message(exc, where, self.names, key)
        return _message(exc, where, self.names)

    def read(self, path: str | os.PathLike, plain: bool = False) -> T:
        """Read and check the file at `path` (a regular file of at most most_bytes); `decode`."""
        path = Path(path)
        return self.decode(read_text(path, self.what, self.most_bytes), str(path), plain)

    def write(self, path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
        """Check `obj` against the declaration, then write it as strict JSON atomically."""
        data = json_bytes(obj, indent)
        try:
            self._decoder.decode(data)
        except msgspec.ValidationError as exc:
            raise SogtError(_message(exc, f"sogt would write a wrong {self.what} to {path}", self.names)) from None
        write_bytes(path, data)


def plain(record) -> Any:
    """A record as it reads back from JSON: dicts (string keys), lists, numbers, strings."""
    return msgspec.json.decode(msgspec.json.encode(record))
