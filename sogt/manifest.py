"""Comparing the recorded settings of a run with a new run's (render manifests, target reports)."""

from __future__ import annotations

import json


def normalised(settings: dict) -> dict:
    """`settings` as it reads back from JSON (tuples become lists), so that it compares equal
    to its recorded copy."""
    return json.loads(json.dumps(settings, allow_nan=False))


def _flat(d: dict, prefix: str = ""):
    for key, value in d.items():
        if isinstance(value, dict) and value:
            yield from _flat(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:39] + "…"


def _is_digest(value) -> bool:
    return isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value)


def differences(recorded: dict, wanted: dict) -> list[str]:
    """'key: recorded there, wanted now' for every setting (dotted key) in which they differ
    ('key: changed' for two content digests); those of options first, then those of digests,
    which follow from them (the objects' digests change with --obj-ids)."""
    a = dict(_flat(recorded)) if isinstance(recorded, dict) else {}
    b = dict(_flat(wanted))
    out = []
    for key in sorted(set(a) | set(b)):
        if a.get(key) != b.get(key):
            digests = _is_digest(a.get(key)) and _is_digest(b.get(key))
            derived = _is_digest(a.get(key)) or _is_digest(b.get(key))
            text = f"{key}: changed" if digests else f"{key}: {_short(a.get(key))} there, {_short(b.get(key))} now"
            out.append((derived, text))
    return [text for _, text in sorted(out, key=lambda item: item[0])]


def summary(found: list[str], most: int = 3) -> str:
    """The first `most` differences on one line."""
    more = f" (and {len(found) - most} more)" if len(found) > most else ""
    return "; ".join(found[:most]) + more
