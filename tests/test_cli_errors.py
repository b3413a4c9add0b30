"""Bad input: one line on stderr, exit code 2, nothing written."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sogt.catalog import load_object_set
from sogt.cli import main
from sogt.testing import make_bop_dataset


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    root = tmp_path_factory.mktemp("pristine")
    return make_bop_dataset(root, load_object_set("demo"), n_images=2, per_image=3, seed=5)


@pytest.fixture
def dataset(pristine, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(pristine, root)
    return root


def listing(root: Path) -> dict:
    return {str(p.relative_to(root)): p.stat().st_size for p in root.rglob("*")}


def run_cli(capsys, *args):
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    err = capsys.readouterr().err.strip()
    return exc.value.code, err


def expect_error(capsys, dataset, args, pattern):
    before = listing(dataset)
    code, err = run_cli(capsys, "targets", str(dataset), *args)
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert pytest.importorskip("re").search(pattern, err), err
    assert listing(dataset) == before


PLY_HEAD = "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"


def used_obj_id(dataset: Path) -> int:
    gt = json.loads((dataset / "train_pbr" / "000000" / "scene_gt.json").read_text())
    return gt["0"][0]["obj_id"]


def test_corrupt_ply(capsys, dataset):
    (dataset / "models" / f"obj_{used_obj_id(dataset):06d}.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n\x00\x01")
    expect_error(capsys, dataset, [], r"obj_0000\d\d\.ply")


def test_empty_mesh(capsys, dataset):
    (dataset / "models" / f"obj_{used_obj_id(dataset):06d}.ply").write_text(
        PLY_HEAD.format(n=0) + "element face 0\nproperty list uchar int vertex_indices\nend_header\n")
    expect_error(capsys, dataset, [], "no triangles")


def test_nan_vertices(capsys, dataset):
    (dataset / "models" / f"obj_{used_obj_id(dataset):06d}.ply").write_text(
        PLY_HEAD.format(n=3) + "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
        "0 0 0\nnan 1 0\n0 1 1\n3 0 1 2\n")
    expect_error(capsys, dataset, [], "NaN")


def test_mesh_in_metres(capsys, dataset):
    import trimesh

    path = dataset / "models" / f"obj_{used_obj_id(dataset):06d}.ply"
    mesh = trimesh.load(path, process=False)
    mesh.vertices = np.asarray(mesh.vertices) / 1000.0
    mesh.export(path, encoding="ascii")
    expect_error(capsys, dataset, [], r"wrong units\? pass --scale 1000")
    (dataset / "models" / "models_info.json").unlink()
    expect_error(capsys, dataset, [], r"metres.*--scale 1000")


def test_unknown_obj_id(capsys, dataset):
    expect_error(capsys, dataset, ["--objects", "99"], "unknown obj_id 99")


def test_singular_K(capsys, dataset):
    path = dataset / "train_pbr" / "000000" / "scene_camera.json"
    cams = json.loads(path.read_text())
    cams["1"]["cam_K"] = [0.0] * 9
    path.write_text(json.dumps(cams))
    expect_error(capsys, dataset, [], "image 1: camera K is singular")


def test_truncated_json(capsys, dataset):
    path = dataset / "train_pbr" / "000000" / "scene_gt.json"
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    expect_error(capsys, dataset, [], r"malformed JSON in .*scene_gt\.json.*truncated")


def test_missing_split(capsys, dataset):
    expect_error(capsys, dataset, ["--split", "test"], "split 'test' not found .*found: train_pbr")


def test_missing_models_info_keys(capsys, dataset):
    path = dataset / "models" / "models_info.json"
    info = json.loads(path.read_text())
    del info[str(used_obj_id(dataset))]["size_x"]
    path.write_text(json.dumps(info))
    expect_error(capsys, dataset, [], "lacks size_x")


def _make_read_only(path: Path) -> bool:
    """chattr +i binds root too; chmod suffices for other users."""
    import os

    if os.geteuid() == 0:
        return subprocess.run(["chattr", "+i", str(path)], capture_output=True).returncode == 0
    path.chmod(0o555)
    return True


def _undo_read_only(path: Path) -> None:
    import os

    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(path)], capture_output=True)
    path.chmod(0o755)


def test_read_only_output_dir(capsys, dataset):
    scene = dataset / "train_pbr" / "000000"
    if not _make_read_only(scene):
        pytest.skip("cannot make a folder read-only here")
    try:
        probe = scene / "probe"
        try:
            probe.write_text("")
            probe.unlink()
            pytest.skip("read-only folders are still writable here")
        except OSError:
            pass
        expect_error(capsys, dataset, [], "read-only or not permitted")
    finally:
        _undo_read_only(scene)


def test_bad_render_settings(capsys, tmp_path):
    out = tmp_path / "out"
    for args, pattern in ((["--spp", "0"], "--spp must be at least 1"), (["--spp", "-3"], "--spp must be at least 1"),
                          (["--workers", "0"], "--workers must be at least 1"),
                          (["--scale", "0"], "--scale must be a positive number"), (["--seed", "-1"], "--seed"),
                          (["--images-per-scene", "0"], "--images-per-scene"), (["--obj-ids", "x"], "--obj-ids takes")):
        code, err = run_cli(capsys, "render", "--out", str(out), "--n", "1", *args)
        assert code == 2 and len(err.splitlines()) == 1 and pattern in err, err
        assert not out.exists()


def test_recipe_render_settings_are_checked(tmp_path):
    from sogt.errors import SogtError
    from sogt.scene.recipe import load_recipe

    bad = (("render.spp", 0), ("render.spp", 2.5), ("render.spp", True), ("render.max_depth", 0),
           ("objects.targets", [0, 0]), ("objects.targets", [5, 2]), ("objects.targets", [1.5, 3]),
           ("objects.distractors", [-1, 2]), ("objects.roughness", [0.2, 1.5]), ("objects.specular", "high"),
           ("room.half_size", -100), ("room.height", 0), ("cameras.radius", [-1, 5]), ("cameras.radius", "far"),
           ("cameras.per_scene", 0), ("lights.point_elevation", [0, 120]), ("physics.max_seconds", float("nan")))
    for key, value in bad:
        with pytest.raises(SogtError, match=key.split(".")[1]):
            load_recipe("bop", {key: value})
    ok = load_recipe("bop", {"render.max_depth": -1, "objects.targets": [1, 1], "objects.distractors": [0, 0],
                             "cameras.radius": [400, 900]})
    assert ok["render"]["max_depth"] == -1 and ok["cameras"]["radius"] == [400, 900]


def test_bad_train_settings(capsys, dataset, tmp_path):
    pytest.importorskip("torch")
    out = tmp_path / "run"
    for args, pattern in ((["--batch", "0"], "--batch must be at least 1"), (["--steps", "0"], "--steps must be"),
                          (["--lr", "-1"], "--lr must be a positive"), (["--lr", "nan"], "--lr must be a positive"),
                          (["--workers", "-1"], "--workers must be at least 0"), (["--seed", "-1"], "--seed must be"),
                          (["--scenes", "5-2"], "ascending ranges")):
        code, err = run_cli(capsys, "train", "--data", str(dataset), "--out", str(out), *args)
        assert code == 2 and len(err.splitlines()) == 1 and pattern in err, err
        assert not out.exists()


def test_bad_targets_settings(capsys, dataset):
    expect_error(capsys, dataset, ["--workers", "0"], "--workers must be at least 1")
    expect_error(capsys, dataset, ["--max-images", "0"], "--max-images must be at least 1")
    expect_error(capsys, dataset, ["--scale", "-1"], "--scale must be a positive number")


def test_show_and_check_need_an_image(capsys, dataset):
    before = listing(dataset)
    for cmd in (["show", str(dataset), "--n", "0"], ["check", str(dataset), "--max-images", "0"]):
        code, err = run_cli(capsys, *cmd)
        assert code == 2 and len(err.splitlines()) == 1 and "must be at least 1" in err, err
    assert listing(dataset) == before


def test_usage_errors_are_one_line(capsys, tmp_path):
    for args in (["render", "--image-format", "gif"], ["render", "--no-such-option"], ["nosuchcommand"],
                 ["render", "--spp", "many"]):
        code, err = run_cli(capsys, *args, "--out", str(tmp_path / "o"))
        assert code == 2 and len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert not (tmp_path / "o").exists()


def test_every_command_has_help(capsys):
    for cmd in ([], ["info"], ["targets"], ["check"]):
        code, _ = run_cli(capsys, *cmd, "--help")
        assert code == 0


def test_check_exit_codes(capsys, dataset):
    code, _ = run_cli(capsys, "check", str(dataset))
    assert code == 0
    path = dataset / "train_pbr" / "000000" / "scene_gt_info.json"
    info = json.loads(path.read_text())
    info["0"][0]["visib_fract"] = 0.123456
    path.write_text(json.dumps(info))
    code, _ = run_cli(capsys, "check", str(dataset))
    assert code == 1
    code, err = run_cli(capsys, "check", str(dataset), "--split", "val")
    assert code == 2 and "split 'val' not found" in err
