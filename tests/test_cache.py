"""sogt.cache: a value computed once per digest, recomputed when the digest or the file changes."""

import json

from sogt.cache import cache_dir, cached_json


def test_a_value_is_computed_once_per_digest(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    calls = []

    def compute():
        calls.append(1)
        return {"a": (1, 2), 3: "x"}

    first = cached_json("kind", "d" * 64, compute)
    again = cached_json("kind", "d" * 64, compute)
    assert first == again == {"a": [1, 2], "3": "x"}  # as JSON reads it back, either way
    assert len(calls) == 1
    assert cache_dir() == tmp_path / "sogt"
    cached_json("kind", "e" * 64, compute)  # another input: computed again
    assert len(calls) == 2


def test_a_stale_or_broken_entry_is_computed_again(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    digest = "f" * 64
    cached_json("kind", digest, lambda: 1)
    (path,) = (tmp_path / "sogt").glob("kind-*.json")
    # Same file name (24 digest characters) for another digest: not trusted.
    path.write_text(json.dumps({"digest": "f" * 24 + "0" * 40, "value": 99}))
    assert cached_json("kind", digest, lambda: 2) == 2
    path.write_text("{ not json")
    assert cached_json("kind", digest, lambda: 3) == 3


def test_an_unwritable_cache_only_costs_the_computing(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))  # a file where the folder should be
    assert cached_json("kind", "a" * 64, lambda: [1]) == [1]
