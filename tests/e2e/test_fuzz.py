"""Property-based fuzzing of every reader (issue 29): Hypothesis takes a small valid input (a
dataset, a recipe, a shard, a results CSV, a detections file, a checkpoint), mutates it, and
checks the contract that holds for any input:

- the command exits 0, 1 or 2 (never 3, sogt's code for a bug), a library reader returns or
  raises SogtError;
- exit 2 prints exactly one line, `error: ...`, and no traceback;
- the input tree is byte for byte unchanged;
- it is done within a time limit (a FIFO must not make it wait for ever).

CI runs FUZZ_EXAMPLES examples per reader (SOGT_FUZZ_EXAMPLES, default 25). Failures replay
from tests/e2e/fuzz-db (read-only here; SOGT_FUZZ_SAVE=1 makes a local run add what it finds to it).
docs/reliability.md records the long local runs.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import re
import shutil
import signal
import tarfile
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.database import DirectoryBasedExampleDatabase, MultiplexedDatabase, ReadOnlyDatabase

from sogt.catalog import load_object_set
from sogt.cli import main
from sogt.errors import SogtError
from sogt.testing import make_bop_dataset
from conftest import ROOT  # noqa: E402

FUZZ_EXAMPLES = int(os.environ.get("SOGT_FUZZ_EXAMPLES", "25"))
TIME_LIMIT_S = 20
_DB_DIR = Path(__file__).parent / "fuzz-db"
_local = DirectoryBasedExampleDatabase(str(ROOT / ".hypothesis" / "fuzz"))
DATABASE = (MultiplexedDatabase(DirectoryBasedExampleDatabase(str(_DB_DIR)), _local)
            if os.environ.get("SOGT_FUZZ_SAVE") == "1" else
            MultiplexedDatabase(ReadOnlyDatabase(DirectoryBasedExampleDatabase(str(_DB_DIR))), _local))
FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None, database=DATABASE, derandomize=False,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
# A tqdm line (what the progress bars leave on a captured stderr).
PROGRESS = re.compile(r".*\d+%\|.*\|.*\]\s*$|^\s*$")


# --- the contract --------------------------------------------------------------------------------
def tree(root: Path) -> dict:
    """Every entry under root: a file's digest, a link's target, 'dir' or the kind of a special file."""
    out = {}
    for p in sorted(root.rglob("*")):
        st_ = os.lstat(p)
        if p.is_symlink():
            out[str(p)] = "link " + os.readlink(p)
        elif p.is_dir():
            out[str(p)] = "dir"
        elif p.is_fifo():
            out[str(p)] = "fifo"
        else:
            out[str(p)] = f"{st_.st_size} " + hashlib.sha256(p.read_bytes()).hexdigest()
    return out


class TimedOut(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds: int):
    def expire(*_):
        raise TimedOut(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def holds_cli_contract(argv: list[str], root: Path) -> tuple[int, str]:
    """Run `sogt ARGV` in this process on inputs under root; assert the contract."""
    before = tree(root)
    err, out = io.StringIO(), io.StringIO()
    code = None
    with time_limit(TIME_LIMIT_S), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            main(argv)
        except SystemExit as exc:
            code = exc.code
    text = err.getvalue()
    lines = [line for line in re.split(r"[\r\n]", text) if not PROGRESS.match(line)]
    assert code in (0, 1, 2), f"exit {code}: {text[-1500:]}"
    assert "Traceback" not in text, text[-1500:]
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith("error: "), text[-1500:]
    else:
        assert all(line.startswith(("warning: ", "error: ")) for line in lines), text[-1500:]
    assert tree(root) == before, "the command changed its input"
    event(f"exit {code}")
    return code, text


def holds_reader_contract(read, root: Path):
    """Call read(); it returns, or raises SogtError with a one-line message; root unchanged."""
    before = tree(root)
    with time_limit(TIME_LIMIT_S):
        try:
            result = read()
        except SogtError as exc:
            assert "\n" not in str(exc), str(exc)
            result = exc
    event("refused" if isinstance(result, SogtError) else "read")
    assert tree(root) == before, "the reader changed its input"
    return result


# --- mutations -----------------------------------------------------------------------------------
NUMBERS = st.one_of(st.integers(-(2 ** 70), 2 ** 70), st.just(10 ** 400), st.just(-(10 ** 400)),
                    st.floats(allow_nan=False, allow_infinity=False),
                    st.sampled_from([0, -1, 1, 0.0, -0.0, 1e308, -1e308, 5e-324, 1e12, 1e13, 65536, 65537]))
VALUES = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=6),
                   st.lists(NUMBERS, max_size=17), st.lists(st.lists(NUMBERS, max_size=5), max_size=3),
                   st.dictionaries(st.text(max_size=4), NUMBERS, max_size=3))
NON_JSON = ("NaN", "Infinity", "-Infinity")


class Dup(dict):
    """A JSON object written with `key` twice."""

    def __init__(self, d, key):
        super().__init__(d)
        self.dup = key


def dumps(v) -> str:
    if isinstance(v, Dup):
        items = list(v.items()) + [(v.dup, v.get(v.dup))]
        return "{" + ", ".join(f"{json.dumps(str(k))}: {dumps(x)}" for k, x in items) + "}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {dumps(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(dumps(x) for x in v) + "]"
    if isinstance(v, str) and v.startswith("\0raw:"):
        return v[5:]
    return json.dumps(v)


def nodes(v, path=()):
    yield path
    if isinstance(v, dict):
        for k in v:
            yield from nodes(v[k], path + (k,))
    elif isinstance(v, list):
        for i, x in enumerate(v):
            yield from nodes(x, path + (i,))


def mutate_value(data, value):
    """A copy of a JSON value with one node replaced, deleted, duplicated or made non-JSON."""
    value = json.loads(json.dumps(value))
    paths = list(nodes(value))
    path = data.draw(st.sampled_from(paths[:4000]), label="path")
    op = data.draw(st.sampled_from(["replace", "replace", "delete", "duplicate", "non-json", "rename"]), label="op")
    if not path:
        return data.draw(VALUES) if op != "non-json" else "\0raw:NaN"
    parent = value
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    if op == "replace":
        parent[key] = data.draw(VALUES, label="value")
    elif op == "non-json":
        parent[key] = "\0raw:" + data.draw(st.sampled_from(NON_JSON))
    elif op == "delete":
        del parent[key]
    elif op == "duplicate" and isinstance(parent, dict):
        holder = value
        for k in path[:-2]:
            holder = holder[k]
        dup = Dup(parent, key)
        if len(path) == 1:
            return dup
        holder[path[-2]] = dup
    elif op == "duplicate":
        parent.insert(key, parent[key])
    elif op == "rename" and isinstance(parent, dict):
        parent[data.draw(st.text(max_size=6), label="new key")] = parent.pop(key)
    return value


def mutate_bytes(data, raw: bytes) -> bytes:
    op = data.draw(st.sampled_from(["flip", "truncate", "insert", "zero-run"]), label="byte op")
    if not raw:
        return data.draw(st.binary(max_size=64))
    at = data.draw(st.integers(0, len(raw) - 1), label="at")
    if op == "flip":
        return raw[:at] + bytes([raw[at] ^ data.draw(st.integers(1, 255))]) + raw[at + 1:]
    if op == "truncate":
        return raw[:at]
    if op == "insert":
        return raw[:at] + data.draw(st.binary(min_size=1, max_size=16)) + raw[at:]
    return raw[:at] + b"\0" * data.draw(st.integers(1, 64)) + raw[at + 64:]


def replace_file(data, path: Path) -> None:
    """Put something that is not the file in its place: a FIFO, a folder, links, nothing."""
    kind = data.draw(st.sampled_from(["fifo", "folder", "link to /dev/zero", "dangling link", "missing",
                                      "link to a folder"]), label="special")
    path.unlink()
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "folder":
        path.mkdir()
    elif kind == "link to /dev/zero":
        path.symlink_to("/dev/zero")
    elif kind == "dangling link":
        path.symlink_to(path.parent / "nothing-here")
    elif kind == "link to a folder":
        path.symlink_to(path.parent)


def mutate_file(data, path: Path) -> None:
    """One mutation of one file: structural (JSON), byte-level, or a special file in its place."""
    how = data.draw(st.sampled_from(["structure", "structure", "bytes", "special"]), label="how")
    if how == "structure" and path.suffix == ".json":
        path.write_text(dumps(mutate_value(data, json.loads(path.read_text()))))
    elif how == "special":
        replace_file(data, path)
    else:
        path.write_bytes(mutate_bytes(data, path.read_bytes()))


# --- inputs --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pristine_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz") / "ds"
    make_bop_dataset(root, load_object_set("demo"), n_images=2, per_image=3, seed=5)
    return root


@contextlib.contextmanager
def copy_of(src: Path):
    with tempfile.TemporaryDirectory(prefix="sogt-fuzz-") as tmp:
        dst = Path(tmp) / src.name
        shutil.copytree(src, dst, symlinks=True)
        try:
            yield dst
        finally:
            for p in dst.rglob("*"):  # a FIFO left in place must not block the clean-up
                if p.is_fifo():
                    p.unlink()


DATASET_FILES = ("camera.json", "models/models_info.json", "train_pbr/000000/scene_gt.json",
                 "train_pbr/000000/scene_camera.json", "train_pbr/000000/scene_gt_info.json",
                 "train_pbr/000000/mask_visib/000001_000001.png", "train_pbr/000000/mask/000000_000002.png",
                 "train_pbr/000000/depth/000001.png", "train_pbr/000000/rgb/000000.png")


@FUZZ
@given(data=st.data())
def test_fuzz_dataset_readers(pristine_dataset, data):
    """`sogt check` reads every record of a split: its JSON files, masks, depth, images, models."""
    with copy_of(pristine_dataset) as ds:
        for rel in data.draw(st.lists(st.sampled_from(DATASET_FILES), min_size=1, max_size=2, unique=True)):
            if (ds / rel).is_file():
                mutate_file(data, ds / rel)
        holds_cli_contract(["check", str(ds)], ds.parent)


@FUZZ
@given(data=st.data())
def test_fuzz_results_csv(pristine_dataset, data):
    with copy_of(pristine_dataset) as ds:
        csv = ds.parent / "r.csv"
        rows = ["scene_id,im_id,obj_id,score,R,t,time", "0,0,1,0.9,1 0 0 0 1 0 0 0 1,0 0 500,-1",
                "0,1,2,0.8,0 -1 0 1 0 0 0 0 1,10 -20 700,0.5"]
        lines = data.draw(st.lists(st.sampled_from(rows[1:]) | st.text(max_size=40), max_size=4))
        text = "\n".join([rows[0]] + lines) + "\n"
        if data.draw(st.booleans()):
            text = mutate_bytes(data, text.encode()).decode("utf-8", "replace")
        csv.write_text(text)
        holds_cli_contract(["eval", "--data", str(ds), "--split", "train_pbr", "--results", str(csv), "--no-vsd"],
                           ds.parent)


@FUZZ
@given(data=st.data())
def test_fuzz_detections(pristine_dataset, data):
    from sogt.eval.predict import read_detections

    good = [{"scene_id": 0, "image_id": 0, "category_id": 1, "bbox": [10, 20, 30, 40], "score": 0.5},
            {"scene_id": 0, "image_id": 1, "category_id": 2, "bbox": [1.5, 2, 3, 4], "time": 0.1}]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "d.json"
        path.write_text(json.dumps(good))
        mutate_file(data, path)
        result = holds_reader_contract(lambda: read_detections(path), Path(tmp))
        if not isinstance(result, SogtError):
            assert all(b[2] > 0 and b[3] > 0 and np.isfinite(b).all() for _, _, b, _ in result)


RECIPE = (ROOT / "scenes" / "bop.toml").read_text()
TOML_VALUES = st.one_of(st.sampled_from(["nan", "inf", "-inf", "true", "false", '"false"', '""', "[]", "[1]",
                                         "[2, 1]", "[-1, 5]", "[0.5, 0.5]", '"preset"', "1e400", "0", "-1",
                                         "99999999999999999999", "1979-05-27", "{a = 1}", '[1, "x"]']),
                        NUMBERS.map(lambda x: json.dumps(x) if not isinstance(x, int) or abs(x) < 2 ** 63 else "1e400"))


@FUZZ
@given(data=st.data())
def test_fuzz_recipe(data):
    """A recipe with lines changed, dropped, repeated or renamed: refused in one line, or
    loaded with every range ordered and every declared key present."""
    from sogt.scene.recipe import Recipe, load_recipe

    lines = RECIPE.splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.integers(0, len(lines) - 1), label="line")
        op = data.draw(st.sampled_from(["value", "value", "drop", "repeat", "rename", "bytes"]), label="op")
        key, eq, _ = lines[k].partition("=")
        if op == "value" and eq:
            lines[k] = f"{key}= {data.draw(TOML_VALUES)}"
        elif op == "drop":
            del lines[k]
        elif op == "repeat":
            lines.insert(k, lines[k])
        elif op == "rename" and eq:
            lines[k] = data.draw(st.from_regex(r"[a-z_]{1,12}", fullmatch=True)) + " =" + lines[k].partition("=")[2]
        elif op == "bytes":
            lines[k] = mutate_bytes(data, lines[k].encode()).decode("utf-8", "replace")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "r.toml"
        path.write_text("\n".join(lines) + "\n")
        result = holds_reader_contract(lambda: load_recipe(str(path)), Path(tmp))
    if not isinstance(result, SogtError):
        assert set(result) == set(Recipe.__struct_fields__)
        for section in result.values():
            for value in section.values():
                if isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value):
                    assert value[0] <= value[1] and all(np.isfinite(value))


@pytest.fixture(scope="module")
def shard_and_table(rendered):
    pytest.importorskip("torch")
    from sogt.train.dataset import ObjectTable

    return rendered / "wds" / "shard-000000.tar", ObjectTable.from_models(rendered / "models")


def _members(path: Path) -> list[tuple[str, bytes]]:
    with tarfile.open(path) as tar:
        return [(m.name, tar.extractfile(m).read()) for m in tar.getmembers()]


def _write_tar(path: Path, members) -> None:
    with tarfile.open(path, "w", format=tarfile.USTAR_FORMAT) as tar:
        for name, kind, payload in members:
            info = tarfile.TarInfo(name)
            info.type = kind
            if kind == tarfile.SYMTYPE:
                info.linkname = payload.decode()
                tar.addfile(info)
            else:
                info.size = len(payload)
                tar.addfile(info, io.BytesIO(payload))


@FUZZ
@given(data=st.data())
def test_fuzz_shard_reader(shard_and_table, data):
    """The trainer's shard reader over a mutated shard: members changed, renamed, repeated,
    made links, or the tar's bytes changed."""
    from sogt.train.dataset import ShardDataset

    shard, table = shard_and_table
    members = [(n, tarfile.REGTYPE, b) for n, b in _members(shard)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "shard-000000.tar"
        op = data.draw(st.sampled_from(["member json", "member bytes", "rename", "repeat", "link", "tar bytes"]))
        k = data.draw(st.integers(0, len(members) - 1), label="member")
        name, kind, payload = members[k]
        if op == "member json" and name.endswith(".json"):
            members[k] = (name, kind, dumps(mutate_value(data, json.loads(payload))).encode())
        elif op == "member bytes":
            members[k] = (name, kind, mutate_bytes(data, payload))
        elif op == "rename":
            members[k] = (data.draw(st.sampled_from([name.replace("000000_", "000000_9", 1), "../" + name, "/x",
                                                     name + "x", name.split(".")[0], "a/" + name])), kind, payload)
        elif op == "repeat":
            members.insert(k, members[k])
        elif op == "link":
            members[k] = (name, tarfile.SYMTYPE, b"/etc/passwd")
        _write_tar(path, members)
        if op == "tar bytes":
            path.write_bytes(mutate_bytes(data, path.read_bytes()))

        def read():
            return sum(len(s) for s in ShardDataset([str(path)], table))

        holds_reader_contract(read, Path(tmp))


CHECKPOINT_HEAD = {"step": 5, "epoch": 0, "in_epoch": 5, "config": {"preset": "cpu-mini", "use_q": True},
                   "net_config": {"n_objects": 1, "backbone": "resnet18", "in_res": 96, "width": 32,
                                  "n_regions": 16, "use_q": True}, "obj_ids": [1]}


def _checkpoint(head) -> bytes:
    import torch

    buf = io.BytesIO()
    body = {"model": {"w": torch.zeros(3)}, "optimizer": {}, "scheduler": {}}
    torch.save({**body, **head} if isinstance(head, dict) else head, buf)
    return buf.getvalue()


@FUZZ
@given(data=st.data())
def test_fuzz_checkpoint_reader(data):
    """A checkpoint whose plain fields are changed, or with flipped, cut or inserted bytes, or
    a special file in its place: the weights-only unpickler and the declared head refuse it in
    one line, or it loads."""
    pytest.importorskip("torch")
    from sogt.train.loop import load_network

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "last.pt"
        how = data.draw(st.sampled_from(["structure", "structure", "bytes", "special"]), label="how")
        head = mutate_value(data, CHECKPOINT_HEAD) if how == "structure" else CHECKPOINT_HEAD
        path.write_bytes(_checkpoint(head))
        if how == "special":
            replace_file(data, path)
        elif how == "bytes":
            path.write_bytes(mutate_bytes(data, path.read_bytes()))
        holds_reader_contract(lambda: load_network(path), Path(tmp))
