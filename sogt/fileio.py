"""Atomic writes and checked reads: nothing half-written, every failure one line."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Any, Iterator

from .errors import SogtError

# The most bytes sogt reads from one file of each kind: far above any real dataset's, below
# what would exhaust memory. Pillow refuses larger images by their pixels as decompression bombs.
MAX_JSON_BYTES = 1 << 30
MAX_IMAGE_BYTES = 1 << 28  # colour, depth, masks, textures
MAX_TARGET_BYTES = 1 << 28  # a target EXR or pickle
MAX_MESH_BYTES = 1 << 31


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
    except OSError as exc:
        raise _os_error(path, exc) from None
    # A fresh name, not a file made in advance: on ext4 a writer that truncates an existing
    # empty file is flushed to disk at close (auto_da_alloc), 0.4 ms for every target EXR.
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(8)}.tmp")
    replaced = False
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
        replaced = True
    except OSError as exc:
        raise _os_error(path, exc) from None
    finally:
        if not replaced:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def keep_copy(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Make `dst` a copy of `src`, atomically: a hard link where the filesystem has them."""
    with atomic_path(dst) as tmp:
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)


def _sorted_keys(obj: Any) -> Any:
    """obj with every dict's keys in bop_toolkit's order: as numbers where all of them are
    integers (image and object ids: "2" before "10"), as text otherwise."""
    if isinstance(obj, dict):
        numeric = all(isinstance(k, int) or (isinstance(k, str) and k.isdecimal() and k.isascii()) for k in obj)
        keys = sorted(obj, key=int if numeric else str)
        return {k: _sorted_keys(obj[k]) for k in keys}
    if isinstance(obj, (list, tuple)):
        return [_sorted_keys(x) if isinstance(x, (dict, list, tuple)) else x for x in obj]
    return obj


def json_text(obj: Any, indent: int | None = None) -> str:
    """Strict JSON: sorted keys (`_sorted_keys`), so the bytes are reproducible; NaN and inf
    are refused, since they are not JSON."""
    return json.dumps(_sorted_keys(obj), indent=indent, allow_nan=False)


def json_bytes(obj: Any, indent: int | None = 2) -> bytes:
    """`json_text` with a final newline, as bytes."""
    return (json_text(obj, indent) + "\n").encode()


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


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def _kind(mode: int) -> str:
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def _read_error(path: Path, what: str, exc: OSError | ValueError) -> SogtError:
    """One line for a failed open or stat; ValueError: a NUL byte in the path."""
    if isinstance(exc, FileNotFoundError):
        return SogtError(f"missing {what}: {path}")
    if getattr(exc, "errno", None) == errno.ENAMETOOLONG:
        return SogtError(f"cannot read {what} {path}: a name in the path is too long")
    return SogtError(f"cannot read {what} {path}: {getattr(exc, 'strerror', None) or exc}")


def _check_stat(path: Path, st: os.stat_result, what: str, most_bytes: int | None) -> None:
    """SogtError unless `st` is that of a regular file of at most most_bytes."""
    if not stat.S_ISREG(st.st_mode):
        raise SogtError(f"{path} is {_kind(st.st_mode)}, not a {what}")
    if most_bytes is not None and st.st_size > most_bytes:
        raise SogtError(f"{path} holds {st.st_size} bytes, more than a {what} may ({most_bytes})")


def regular_file(path: str | os.PathLike, what: str = "file", most_bytes: int | None = None) -> Path:
    """`path` if it is a regular file (through links) of at most most_bytes; SogtError naming
    it otherwise. Call it before handing a path to a library that opens it: a FIFO would make
    that library wait for ever."""
    path = Path(path)
    try:
        st = os.stat(path)
    except (OSError, ValueError) as exc:
        raise _read_error(path, what, exc) from None
    _check_stat(path, st, what, most_bytes)
    return path


def read_bytes(path: str | os.PathLike, what: str = "file", most_bytes: int = MAX_JSON_BYTES,
               head: int | None = None) -> bytes:
    """The content (its first `head` bytes, if given) of a regular file of at most most_bytes;
    SogtError naming it otherwise.

    Opened without blocking and checked on the open descriptor, so that a FIFO or a device
    put in a file's place is refused at once, whatever it was when the caller looked.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except (OSError, ValueError) as exc:
        raise _read_error(path, what, exc) from None
    try:
        st = os.fstat(fd)
        _check_stat(path, st, what, most_bytes)
        # os.read, not a file object: a job reads a million mask headers before it starts.
        want = most_bytes + 1 if head is None else head
        chunks, got = [], 0
        while got < want:
            chunk = os.read(fd, min(want - got, max(st.st_size + 1, 1 << 16)))
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
        return chunks[0] if len(chunks) == 1 else b"".join(chunks)
    except OSError as exc:
        raise _read_error(path, what, exc) from None
    finally:
        os.close(fd)


def read_text(path: str | os.PathLike, what: str = "file", most_bytes: int = MAX_JSON_BYTES) -> str:
    """A UTF-8 text file's content; a missing, unreadable, special, over-long or non-UTF-8
    file raises SogtError."""
    path = Path(path)
    data = read_bytes(path, what, most_bytes)
    if data.startswith(b"\xef\xbb\xbf"):  # Excel's "CSV UTF-8", Notepad's "UTF-8 with BOM"
        raise SogtError(f"{path} starts with a UTF-8 byte-order mark, which JSON, TOML and bop_toolkit's "
                        f"CSV reader do not take; save it as UTF-8 without one")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SogtError(f"{path} is not UTF-8 text (byte {exc.start})") from None


def _unique_keys(pairs: list) -> dict:
    out = dict(pairs)
    if len(out) != len(pairs):
        seen = set()
        key = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise ValueError(f"the key {key!r} appears twice")
    return out


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def parse_json(text: str | bytes, where: str) -> Any:
    """Strict JSON from text or UTF-8 bytes: NaN, Infinity and duplicate keys (which Python's
    json would keep the last of) are refused; SogtError naming `where`."""
    try:
        return json.loads(text, parse_constant=_refuse_constant, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise SogtError(f"malformed JSON in {where} (line {exc.lineno}: {exc.msg}); is it truncated?") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise SogtError(f"malformed JSON in {where}: {exc}") from None
    except RecursionError:
        raise SogtError(f"malformed JSON in {where}: nested too deeply") from None


def read_json(path: str | os.PathLike) -> Any:
    """Read a strict JSON file (`parse_json`); a missing, special, non-UTF-8 or malformed file
    raises SogtError naming it."""
    path = Path(path)
    return parse_json(read_text(path, "JSON file"), str(path))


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
