"""Atomic writes and checked reads: nothing half-written, every failure one line."""

from __future__ import annotations

import contextlib
import errno
import json
import os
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


def write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> None:
    """Write `obj` as JSON (sorted keys, so the bytes are reproducible) atomically."""
    write_bytes(path, (json.dumps(obj, indent=indent, sort_keys=True) + "\n").encode())


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file; a missing or malformed file raises SogtError naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SogtError(f"missing file: {path}") from None
    except OSError as exc:
        raise SogtError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SogtError(f"malformed JSON in {path} (line {exc.lineno}: {exc.msg}); is it truncated?") from None


def ensure_writable_dir(path: str | os.PathLike) -> Path:
    """Create `path` if needed and prove that a file can be written in it."""
    path = Path(path)
    with atomic_path(path / ".sogt-write-probe") as tmp:
        tmp.write_bytes(b"")
    with contextlib.suppress(OSError):
        (path / ".sogt-write-probe").unlink()
    return path


def remove_stale_temporaries(folder: str | os.PathLike) -> int:
    """Delete the `.name.*.tmp` files a killed run left in `folder`; returns how many."""
    removed = 0
    for tmp in Path(folder).glob(".*.tmp"):
        with contextlib.suppress(OSError):
            tmp.unlink()
            removed += 1
    return removed
