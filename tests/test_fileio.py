"""sogt.fileio: atomic writes (nothing half-written, the old file kept when a writer fails),
first-writer-wins creation, checked reads (special files, size limits, encodings) and
strict JSON."""

import json
import os

import pytest

from sogt.errors import SogtError
from sogt.fileio import (atomic_path, create_json, ensure_writable_dir, json_bytes, keep_copy, parse_json,
                         read_bytes, read_json, read_text, regular_file, remove_stale_temporaries, write_bytes,
                         write_json)


def test_a_failing_writer_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "out.json"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(path) as tmp:
            assert tmp.parent == tmp_path and tmp != path
            tmp.write_text("half")
            raise RuntimeError("the writer dies")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
    new = tmp_path / "sub" / "new.bin"  # and with no old file: nothing at all
    with pytest.raises(RuntimeError):
        with atomic_path(new) as tmp:
            tmp.write_bytes(b"x")
            raise RuntimeError
    assert list(new.parent.iterdir()) == []


def test_the_temporary_is_the_writer_s_to_create_and_a_killed_one_s_is_found(tmp_path):
    # Not made in advance: a writer that truncates an existing file on ext4 is flushed at close.
    path = tmp_path / "t.exr"
    with atomic_path(path) as tmp:
        assert not tmp.exists()
        tmp.write_bytes(b"half")
        assert remove_stale_temporaries(tmp_path, path.name) == 1  # what a kill here would leave
        tmp.write_bytes(b"whole")
    assert path.read_bytes() == b"whole"
    with atomic_path(path) as first, atomic_path(path) as second:
        assert first != second  # two writers of one file never share a temporary
        first.write_bytes(b"1")
        second.write_bytes(b"2")
    assert path.read_bytes() == b"1" and sorted(p.name for p in tmp_path.iterdir()) == ["t.exr"]


def test_write_json_refuses_nan_before_touching_the_file(tmp_path):
    path = tmp_path / "a.json"
    write_json(path, {"b": 1, "a": [1.5, None]})
    assert path.read_bytes() == b'{\n  "a": [\n    1.5,\n    null\n  ],\n  "b": 1\n}\n'  # sorted, final newline
    assert oct(path.stat().st_mode & 0o777) == "0o644"
    with pytest.raises(ValueError):
        write_json(path, {"a": float("nan")})
    assert read_json(path) == {"a": [1.5, None], "b": 1}
    assert json_bytes({"z": 1, "y": 2}, indent=None) == b'{"y": 2, "z": 1}\n'


def test_write_bytes_replaces_and_keep_copy_copies(tmp_path):
    src = tmp_path / "src"
    write_bytes(src, b"one")
    write_bytes(src, b"two")
    keep_copy(src, tmp_path / "deep" / "dst")
    assert (tmp_path / "deep" / "dst").read_bytes() == b"two"
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_create_json_lets_the_first_writer_win(tmp_path):
    path = tmp_path / "claim.json"
    assert create_json(path, {"by": 1}) is True
    assert create_json(path, {"by": 2}) is False
    assert read_json(path) == {"by": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["claim.json"]


def test_reads_refuse_missing_folders_fifos_and_oversized_files(tmp_path):
    with pytest.raises(SogtError, match=r"^missing JSON file: .*none\.json$"):
        read_json(tmp_path / "none.json")
    with pytest.raises(SogtError, match=r"is a folder, not a image"):
        read_bytes(tmp_path, "image")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)  # reading it would wait for a writer for ever
    with pytest.raises(SogtError, match=r"is a FIFO, not a mesh"):
        read_bytes(fifo, "mesh")
    with pytest.raises(SogtError, match=r"is a FIFO, not a mesh"):
        regular_file(fifo, "mesh")
    big = tmp_path / "big"
    big.write_bytes(b"x" * 101)
    with pytest.raises(SogtError, match=r"holds 101 bytes, more than a target may \(100\)"):
        read_bytes(big, "target", most_bytes=100)
    with pytest.raises(SogtError, match=r"more than a target may \(100\)"):
        regular_file(big, "target", most_bytes=100)
    assert read_bytes(big, most_bytes=101) == b"x" * 101  # the limit itself is allowed
    assert read_bytes(big, head=3) == b"xxx"
    assert read_bytes(big, head=500) == b"x" * 101
    (tmp_path / "empty").write_bytes(b"")
    assert read_bytes(tmp_path / "empty") == b"" and read_bytes(tmp_path / "empty", head=24) == b""
    data = os.urandom(3 << 20)  # more than one read's worth
    (tmp_path / "large").write_bytes(data)
    assert read_bytes(tmp_path / "large", most_bytes=len(data)) == data
    link = tmp_path / "link"
    link.symlink_to(big)
    assert regular_file(link) == link  # through links
    with pytest.raises(SogtError, match="a name in the path is too long"):
        read_bytes(tmp_path / ("n" * 300))


def test_read_text_refuses_a_bom_and_other_encodings(tmp_path):
    path = tmp_path / "t.json"
    path.write_bytes(b"\xef\xbb\xbf{}")
    with pytest.raises(SogtError, match="byte-order mark"):
        read_text(path)
    path.write_bytes(b'{"a": "\xe9"}')  # Latin-1
    with pytest.raises(SogtError, match=r"is not UTF-8 text \(byte 7\)"):
        read_json(path)
    path.write_bytes('{"é": 1}'.encode())
    assert read_json(path) == {"é": 1}


@pytest.mark.parametrize("text, message", [
    ('{"a": 1, "a": 2}', "the key 'a' appears twice"),
    ('{"a": NaN}', "NaN is not JSON"),
    ('[Infinity]', "Infinity is not JSON"),
    ('{"a": [1, 2', r"line 1: .*is it truncated\?"),
    ("[" * 100000, "nested too deeply|malformed JSON"),
])
def test_parse_json_is_strict(text, message):
    with pytest.raises(SogtError, match=rf"^malformed JSON in here.json.*({message})") as err:
        parse_json(text, "here.json")
    assert "\n" not in str(err.value)


def test_parse_json_takes_bytes_and_nested_duplicates_are_caught():
    assert parse_json(b'{"a": {"b": [1, 2.5]}}', "x") == {"a": {"b": [1, 2.5]}}
    with pytest.raises(SogtError, match="'b' appears twice"):
        parse_json('{"a": [{"b": 1, "b": 1}]}', "x")
    assert json.loads('{"a": 1, "a": 2}') == {"a": 2}  # what Python's json would have kept


def test_ensure_writable_dir(tmp_path):
    made = ensure_writable_dir(tmp_path / "a" / "b")
    assert made.is_dir() and list(made.iterdir()) == []  # the probe is gone
    (tmp_path / "file").write_text("")
    with pytest.raises(SogtError, match="is a file, not a folder"):
        ensure_writable_dir(tmp_path / "file")
    with pytest.raises(SogtError, match=r"cannot create .*file/x: .*file is a file"):
        ensure_writable_dir(tmp_path / "file" / "x")


def test_remove_stale_temporaries_takes_only_the_named_temporaries(tmp_path):
    for name in (".scene_gt.json.abc.tmp", ".scene_gt.json.def.tmp", ".other.json.x.tmp", "scene_gt.json",
                 ".scene_gt.json.abc.probe"):
        (tmp_path / name).write_text("")
    assert remove_stale_temporaries(tmp_path, "scene_gt.json") == 2
    assert remove_stale_temporaries(tmp_path) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [".scene_gt.json.abc.probe", "scene_gt.json"]


def test_json_keys_sort_as_bop_toolkit_writes_them(tmp_path):
    """bop_toolkit's save_json writes a scene's images (and models_info's objects) in the order
    of their integer ids; every other dict's keys sort as text, as json's sort_keys."""
    scene = {str(im_id): [{"obj_id": 1, "cam_t_m2c": [0, 0, im_id], "cam_R_m2c": [1] * 9}]
             for im_id in (11, 2, 10, 0, 1, 100, 3)}
    write_json(tmp_path / "scene_gt.json", scene)
    text = (tmp_path / "scene_gt.json").read_text()
    top = [line.split('"')[1] for line in text.splitlines() if line.startswith('  "')]
    assert top == ["0", "1", "2", "3", "10", "11", "100"]
    assert json.loads(text) == scene
    assert text.index('"cam_R_m2c"') < text.index('"cam_t_m2c"') < text.index('"obj_id"')
    # Not all integers: text order; and the bytes never depend on the insertion order.
    mixed = {"10": 1, "2": 2, "a": 3}
    assert list(json.loads(json_bytes(mixed))) == ["10", "2", "a"]
    assert json_bytes(dict(reversed(scene.items()))) == json_bytes(scene)
    assert list(json.loads(json_bytes({"x": [{"9": 0, "10": 1}]}))["x"][0]) == ["9", "10"]
