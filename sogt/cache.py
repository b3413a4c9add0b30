"""An on-disk cache for results that are pure functions of files' contents (the check of the
distractor pool, the symmetries of a mesh), under $XDG_CACHE_HOME/sogt. A result is stored
under the digest of what it was computed from, so a changed input is computed again; a
missing or unwritable cache only costs the time of computing."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

from .errors import SogtError
from .fileio import read_json, write_json


def cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sogt"


def cached_json(kind: str, digest: str, compute: Callable[[], Any]) -> Any:
    """compute()'s JSON value, read from the cache when an earlier call stored it under
    (kind, digest). The value comes back as JSON reads it either way (lists, string keys)."""
    path = cache_dir() / f"{kind}-{digest[:24]}.json"
    try:
        stored = read_json(path)
        if isinstance(stored, dict) and stored.get("digest") == digest and "value" in stored:
            return stored["value"]
    except SogtError:
        pass
    value = json.loads(json.dumps(compute(), allow_nan=False))
    try:
        write_json(path, {"digest": digest, "value": value}, indent=None)
    except SogtError:
        pass
    return value
