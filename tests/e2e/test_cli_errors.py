"""Bad settings: one line on stderr, exit code 2, nothing written (the table of broken files is
test_bad_input.py)."""

import json
import shutil
from pathlib import Path

import pytest

from sogt.catalog import load_object_set
from sogt.cli import main
from sogt.testing import make_bop_dataset
from conftest import ROOT  # noqa: E402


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
                          (["--clip-grad", "-1"], "--clip-grad must be"), (["--clip-grad", "inf"], "--clip-grad must be"),
                          (["--workers", "-1"], "--workers must be at least 0"), (["--seed", "-1"], "--seed must be"),
                          (["--scenes", "5-2"], "ascending ranges"), (["--augment", "1.5"], "--augment must be a strength"),
                          (["--augment", "nan"], "--augment must be a strength")):
        code, err = run_cli(capsys, "train", "--data", str(dataset), "--out", str(out), *args)
        assert code == 2 and len(err.splitlines()) == 1 and pattern in err, err
        assert not out.exists()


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


def test_a_message_with_newlines_stays_one_line_and_whole(capsys, tmp_path):
    code, err = run_cli(capsys, "show", str(tmp_path / "such\nfolder"))
    assert code == 2 and len(err.splitlines()) == 1
    assert err == f"error: dataset folder not found: {tmp_path}/such\\nfolder"


def test_an_os_error_from_reading_input_is_one_line_naming_the_file(capsys, monkeypatch, tmp_path):
    import sogt.jobs.info

    def unreadable(_):
        raise PermissionError(13, "Permission denied", str(tmp_path / "x.json"))

    monkeypatch.setattr(sogt.jobs.info, "info_lines", unreadable)
    code, err = run_cli(capsys, "info")
    assert (code, err) == (2, f"error: {tmp_path}/x.json: Permission denied")


@pytest.mark.parametrize("debug", ["0", "1"])
def test_a_bug_is_one_line_with_its_traceback_in_a_file(capsys, monkeypatch, tmp_path, debug):
    import sogt.jobs.info
    from sogt.cli import INTERNAL_ERROR

    def bug(_):
        raise KeyError("a\nb")

    monkeypatch.setattr(sogt.jobs.info, "info_lines", bug)
    monkeypatch.setenv("SOGT_DEBUG", debug)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile
    monkeypatch.setattr(tempfile, "tempdir", None)
    code, err = run_cli(capsys, "info")
    last = err.splitlines()[-1]
    assert code == INTERNAL_ERROR != 2
    assert last.startswith("internal error: KeyError: 'a\\nb' (traceback in ") and "SOGT_DEBUG=1" in last
    log = Path(last.split("traceback in ")[1].split(";")[0])
    assert log.parent == tmp_path and "Traceback (most recent call last)" in log.read_text()
    assert ("Traceback" in err) == (debug == "1")
    if debug == "0":
        assert len(err.splitlines()) == 1


def test_train_that_fails_on_its_first_batch_leaves_no_run_folder(capsys, dataset, tmp_path):
    """The dataset has no targets: the index is fine, the first batch is not."""
    pytest.importorskip("torch")
    run = tmp_path / "run"
    code, err = run_cli(capsys, "train", "--data", str(dataset), "--out", str(run), "--preset", "cpu-mini",
                        "--steps", "2", "--batch", "2", "--workers", "0")
    last = err.splitlines()[-1]  # after the progress bar
    assert code == 2 and last.startswith("error: missing target") and "run `sogt targets`" in last, err
    assert not run.exists()


def test_train_with_a_wrong_data_folder_says_so_at_once(capsys, tmp_path):
    code, err = run_cli(capsys, "train", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "run"))
    assert (code, err) == (2, f"error: dataset folder not found: {tmp_path}/nothing")
    assert not (tmp_path / "run").exists()
    # At once: before torch (seconds to import) is loaded.
    import subprocess
    import sys

    code = ("import sys\nfrom sogt.cli import main\ntry:\n    main(['train', '--data', sys.argv[1], '--out', sys.argv[2]])\n"
            "except SystemExit as e:\n    print(e.code, 'torch' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "nothing"), str(tmp_path / "run")],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.stdout.split() == ["2", "False"], proc.stdout + proc.stderr


def test_check_of_a_split_without_instances_passes_and_says_so(capsys, dataset):
    scene = dataset / "train_pbr" / "000000"
    for name in ("scene_gt.json", "scene_gt_info.json"):
        data = json.loads((scene / name).read_text())
        (scene / name).write_text(json.dumps({k: [] for k in data}))
    with pytest.raises(SystemExit) as exc:
        main(["check", str(dataset)])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and "holds no GT instance of a model" in out, out


def test_estimates_of_objects_not_in_their_image_are_announced(capsys, dataset, tmp_path):
    gt = json.loads((dataset / "train_pbr" / "000000" / "scene_gt.json").read_text())
    g = gt["0"][0]
    rows = [f"0,0,{g['obj_id']},1.0,{' '.join(map(str, g['cam_R_m2c']))},{' '.join(map(str, g['cam_t_m2c']))},-1",
            "0,0,42,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1", "7,0,1,1.0,1 0 0 0 1 0 0 0 1,0 0 500,-1"]
    csv = tmp_path / "r.csv"
    csv.write_text("scene_id,im_id,obj_id,score,R,t,time\n" + "\n".join(rows) + "\n")
    code, err = run_cli(capsys, "eval", "--data", str(dataset), "--split", "train_pbr", "--results", str(csv), "--no-vsd")
    assert code == 0
    assert err.startswith("warning: 2 of 3 estimates name an object that is not in their image") and \
        "first: scene 0 image 0 obj_id 42" in err, err
