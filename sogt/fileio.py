"""Atomic writes and checked reads: nothing half-written, every failure one line."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

from .errors import SogtError


def _os_error(path: Path, exc: OSError) -> SogtError:
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return SogtError(f"cannot write {path}: the location is read-only or not permitted")
    if exc.errno == errno.ENOSPC:
        return SogtError(f"cannot write {path}: no space left on the device")
    return SogtError(f"cannot write {path}: {exc.strerror or exc}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; it replaces `path` only if the block succeeds."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise _os_error(path, exc) from None
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        raise _os_error(path, exc) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def keep_copy(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Make `dst` a copy of `src`, atomically: a hard link where the filesystem has them."""
    with atomic_path(dst) as tmp:
        tmp.unlink()
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)


def json_bytes(obj: Any, indent: int | None = 2) -> bytes:
    """Strict JSON (sorted keys, so the bytes are reproducible; NaN and inf are refused, since
    they are not JSON) with a final newline."""
    return (json.dumps(obj, indent=indent, sort_keys=True, allow_nan=False) + "\n").encode()


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    """Write `obj` as strict JSON (`json_bytes`) atomically."""
    write_bytes(path, json_bytes(obj, indent))


def create_json(path: str | os.PathLike, obj: Any) -> bool:
    """Write `obj` as JSON at `path` only if nothing is there yet, atomically even against
    another process doing the same; returns whether this call created it."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise _os_error(path, exc) from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(json_bytes(obj))
        os.chmod(tmp, 0o644)
        os.link(tmp, path)  # fails if the name exists: the first writer wins
        return True
    except FileExistsError:
        return False
    except OSError as exc:
        raise _os_error(path, exc) from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def read_text(path: str | os.PathLike, what: str = "file") -> str:
    """A UTF-8 text file's content; a missing, unreadable or non-UTF-8 file raises SogtError."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SogtError(f"missing {what}: {path}") from None
    except IsADirectoryError:
        raise SogtError(f"{path} is a folder, not a {what}") from None
    except OSError as exc:
        raise SogtError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SogtError(f"{path} is not UTF-8 text (byte {exc.start})") from None


def parse_json(text: str | bytes, where: str) -> Any:
    """Strict JSON (no NaN or Infinity) from text or UTF-8 bytes; SogtError naming `where`."""
    try:
        return json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as exc:
        raise SogtError(f"malformed JSON in {where} (line {exc.lineno}: {exc.msg}); is it truncated?") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise SogtError(f"malformed JSON in {where}: {exc}") from None
    except RecursionError:
        raise SogtError(f"malformed JSON in {where}: nested too deeply") from None


def read_json(path: str | os.PathLike) -> Any:
    """Read a strict JSON file (no NaN or Infinity); a missing, non-UTF-8 or malformed file
    raises SogtError naming it."""
    path = Path(path)
    return parse_json(read_text(path), str(path))


def is_number(x) -> bool:
    """A finite JSON number (not a bool, not a string)."""
    return type(x) in (int, float) and math.isfinite(x)


def is_count(x) -> bool:
    """A whole JSON number >= 0."""
    return type(x) is int and x >= 0


def are_numbers(value, n: int) -> bool:
    """A JSON list of n finite numbers."""
    return isinstance(value, list) and len(value) == n and all(is_number(x) for x in value)


def object_problem(entry, keys) -> str | None:
    """Why `entry` is not a JSON object holding `keys` (None if it is)."""
    if not isinstance(entry, dict):
        return "is not a JSON object"
    missing = [k for k in keys if k not in entry]
    return f"lacks {', '.join(missing)}" if missing else None


def read_id_keyed_json(path: str | os.PathLike, id_name: str) -> dict[int, Any]:
    """A JSON file holding an object keyed by whole numbers (image ids, obj_ids) as {id: value};
    SogtError naming the file otherwise. id_name names the ids in messages."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict):
        raise SogtError(f"{path} must hold a JSON object keyed by {id_name}")
    out = {}
    for key, value in data.items():
        if not (key.isdigit() and key.isascii()):
            raise SogtError(f"{path}: key '{key}' is not an {id_name}")
        out[int(key)] = value
    return out


def ensure_writable_dir(path: str | os.PathLike) -> Path:
    """Create folder `path` if needed and prove that a file can be written in it."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise SogtError(f"{path} is a file, not a folder")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise SogtError(f"cannot create {path}: {parent} is a file")
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
        # Not *.tmp: another run's cleaning of temporaries must not take it away.
        fd, probe = tempfile.mkstemp(prefix=".sogt-write-probe.", suffix=".probe", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise _os_error(path, exc) from None
    return path


def remove_stale_temporaries(folder: str | os.PathLike, name: str = "*") -> int:
    """Delete the `.NAME.*.tmp` files that killed writes of files called NAME (a glob; all by
    default) left in `folder`; returns how many. Only for folders, or names, that no live
    run is writing."""
    removed = 0
    for tmp in Path(folder).glob(f".{name}.*.tmp"):
        with contextlib.suppress(OSError):
            tmp.unlink()
            removed += 1
    return removed
