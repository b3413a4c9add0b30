"""sogt.cli, the thin click shell: its commands and help, option defaults taken from
sogt.train.defaults and sogt.bop.paths, options handed to the jobs as given, the id parsers,
and the error boundary's one-line messages and exit codes."""

import re
import subprocess
import sys
from types import SimpleNamespace

import pytest
from click.testing import CliRunner

import sogt
from conftest import ROOT
from sogt.bop import paths
from sogt.cli import _ids, _scene_ids, cli, main, one_line
from sogt.errors import SogtError
from sogt.jobs.check import CheckReport
from sogt.scene.recipe import CROP_REGIONS, DENOISE_QUALITIES
from sogt.train.defaults import DEFAULT_LOSS_MASK, LOSS_MASKS, TRAIN_DEFAULTS, augment_strength

COMMANDS = {"info", "targets", "check", "render", "show", "train", "eval"}


def help_of(*command) -> str:
    """A command's --help, one option per line (no wrapping)."""
    result = CliRunner().invoke(cli, [*command, "--help"], terminal_width=10000, max_content_width=10000)
    assert result.exit_code == 0, result.output
    return result.output


def option(text: str, name: str) -> tuple[list[str] | None, str | None, str]:
    """(choices or None, the shown default or None, the whole line) of option `name` in a help."""
    line = next(x for x in text.splitlines() if x.strip().startswith(name + " ") or x.strip() == name)
    choices = re.match(rf"\s*{re.escape(name)} \[([^\]]+)\]", line)
    default = re.search(r"\[default: ([^\]]+)\]", line)
    return (choices.group(1).split("|") if choices else None, default.group(1) if default else None, line)


def run_main(capsys, *args) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(list(args))
    captured = capsys.readouterr()
    return exc.value.code, captured.out, captured.err


def test_help_lists_every_command_and_each_has_its_own():
    result = CliRunner().invoke(cli, ["--help"])
    assert result.exit_code == 0
    listed = set(re.findall(r"^  (\w+)\s{2,}", result.output.split("Commands:")[1], re.M))
    assert listed == COMMANDS == set(cli.commands)
    for name in COMMANDS:
        assert cli.commands[name].help.splitlines()[0].rstrip(".") in help_of(name).replace("\n  ", " ")
    assert CliRunner().invoke(cli, ["--version"]).output.strip() == f"sogt, version {sogt.__version__}"


def test_train_defaults_shown_are_the_presets():
    text = help_of("train")
    full, mini = TRAIN_DEFAULTS["full"], TRAIN_DEFAULTS["cpu-mini"]
    _, lr, _ = option(text, "--lr")
    numbers = re.fullmatch(r"full: ([\d.e-]+); cpu-mini: ([\d.e-]+), ([\d.e-]+) beyond ([\d,]+) steps", lr)
    assert numbers, lr
    assert float(numbers[1]) == full.lr_for(10**9) and float(numbers[2]) == mini.lr
    assert float(numbers[3]) == mini.lr_long and int(numbers[4].replace(",", "")) == mini.long_run
    assert mini.lr_for(mini.long_run) == mini.lr and mini.lr_for(mini.long_run + 1) == mini.lr_long
    _, batch, _ = option(text, "--batch")
    assert batch == f"full: {full.batch}; cpu-mini: {mini.batch}"
    _, augment, _ = option(text, "--augment")
    shown = re.fullmatch(r"full: 1; cpu-mini: steps/([\d,]+), at most 1", augment)
    assert shown, augment
    full_at = int(shown[1].replace(",", ""))
    for steps in (1, full_at // 3, full_at, 5 * full_at):  # what the help says is what it does
        assert augment_strength("cpu-mini", steps) == min(1.0, steps / full_at)
        assert augment_strength("full", steps) == 1.0
    _, jitter, _ = option(text, "--jitter")
    assert full.jitter_floor <= 0 < mini.jitter_floor
    assert jitter == f"the augmentation strength (without --augment, at least {mini.jitter_floor:g} for cpu-mini)"
    assert option(text, "--loss-mask")[:2] == (list(LOSS_MASKS), DEFAULT_LOSS_MASK)
    assert option(text, "--layout")[:2] == (list(paths.TRAIN_LAYOUTS), paths.LAYOUT_SOGT)
    assert option(text, "--preset")[0] == list(TRAIN_DEFAULTS)


def test_paths_defaults_and_choices_in_the_other_commands():
    for command in ("targets", "check", "render", "show", "train"):
        assert option(help_of(command), "--split")[1] == paths.DEFAULT_SPLIT, command
    assert option(help_of("targets"), "--layout")[:2] == (list(paths.LAYOUTS), paths.LAYOUT_SOGT)
    render = help_of("render")
    assert option(render, "--format")[:2] == (list(paths.OUTPUT_FORMATS), paths.FORMAT_BOP)
    assert option(render, "--layout")[:2] == (list(paths.LAYOUTS), paths.LAYOUT_SOGT)
    assert option(render, "--image-format")[:2] == (list(paths.RGB_FORMATS), paths.RGB_FORMATS[0])
    assert option(render, "--denoise-quality")[0] == list(DENOISE_QUALITIES)
    assert option(render, "--crop-region")[0] == list(CROP_REGIONS)


def test_a_bad_option_exits_2_with_one_line(capsys):
    for args, pattern in ((["render", "--bogus"], r"^error: No such option.*--bogus.*; see 'sogt render --help'$"),
                          (["targets", "x", "--layout", "nope"], r"^error: Invalid value for '--layout'.*'nope'"),
                          (["check"], r"^error: Missing argument 'DATASET_DIR'; see 'sogt check --help'$"),
                          (["nosuch"], r"^error: No such command 'nosuch'")):
        code, out, err = run_main(capsys, *args)
        assert code == 2 and out == "", args
        assert len(err.splitlines()) == 1 and re.match(pattern, err.strip()), err


def test_check_hands_its_options_to_the_job_and_exits_1_on_failure(monkeypatch):
    import sogt.jobs.check as job

    calls = []

    def fake(*args, **kwargs):
        calls.append((args, kwargs))
        return CheckReport(images=1, instances=2, errors=["broken"] if len(calls) > 1 else [])

    monkeypatch.setattr(job, "run_check", fake)
    runner = CliRunner()
    ok = runner.invoke(cli, ["check", "DS", "--split", "val", "--scale", "1000", "--max-images", "3",
                             "--iou-min", "0.5", "--variant", "scalar_rgb"])
    assert ok.exit_code == 0 and ok.output == CheckReport(images=1, instances=2).summary() + "\n"
    assert calls[0] == (("DS", "val", None, 1000.0, 3, 0.5), {"variant": "scalar_rgb"})
    failed = runner.invoke(cli, ["check", "DS"])
    assert failed.exit_code == 1 and "error: broken" in failed.output
    assert calls[1] == (("DS", paths.DEFAULT_SPLIT, None, 1.0, None, 0.9), {"variant": None})


def test_render_passes_only_the_recipe_options_given(monkeypatch):
    import sogt.jobs.render as job

    seen = {}

    def fake(out, **kwargs):
        seen.update(kwargs, out=out)
        return SimpleNamespace(images=4, skipped_drops=0, images_per_s=2.0, stage_seconds={"gt": 2.0, "rgb": 6.0})

    monkeypatch.setattr(job, "run_render", fake)
    result = CliRunner().invoke(cli, ["render", "--out", "O", "--crop-spp", "4", "--obj-ids", "1, 5",
                                      "--shard", "1/3", "--denoise-quality", "fast"])
    assert result.exit_code == 0, result.output
    assert result.output == "4 images (0 drops already done), 2.00 images/s; seconds per image: gt 0.50, rgb 1.50\n"
    assert seen["out"] == "O" and seen["obj_ids"] == [1, 5] and seen["shard"] == (1, 3)
    assert seen["recipe_overrides"] == {"render.crop_spp": 4, "render.denoise_quality": "fast"}
    assert (seen["objects"], seen["n"], seen["seed"], seen["recipe"], seen["fmt"], seen["layout"]) == \
        ("demo", 25, 0, "bop", paths.FORMAT_BOP, paths.LAYOUT_SOGT)
    assert seen["spp"] is None and seen["denoise"] is None and seen["split"] == paths.DEFAULT_SPLIT


def test_info_prints_the_job_s_lines(monkeypatch):
    import sogt.jobs.info as job

    monkeypatch.setattr(job, "info_lines", lambda root: [f"root {root}", "second"])
    assert CliRunner().invoke(cli, ["info", "--bop-root", "B"]).output == "root B\nsecond\n"


def test_ids_and_scene_ids():
    assert _ids(None) is None and _ids("") is None
    assert _ids("1, 2,3,") == [1, 2, 3]
    with pytest.raises(SogtError, match="--obj-ids takes comma-separated integer ids, got '1,x'"):
        _ids("1,x", "--obj-ids")
    assert _scene_ids(None) is None
    assert _scene_ids("0-3,7") == [0, 1, 2, 3, 7]
    assert _scene_ids("5, 2-3, 3") == [2, 3, 5]
    assert _scene_ids(f"{paths.MAX_SCENE_ID}") == [paths.MAX_SCENE_ID]
    for bad in ("3-1", "-1", "a", "1-", f"{paths.MAX_SCENE_ID + 1}", "1,,2"):
        with pytest.raises(SogtError, match=r"--val-scenes takes scene ids \(0 to 999999\)"):
            _scene_ids(bad, "--val-scenes")


def test_one_line():
    assert one_line(SogtError("two\nlines\r")) == "two\\nlines"  # trailing whitespace stripped, inner kept
    wrapped = RuntimeError("Caught ValueError in DataLoader worker process 0.\nOriginal Traceback (most recent "
                           "call last):\n  File \"x.py\", line 1\nValueError: the real message")
    assert one_line(wrapped) == "the real message"
    assert one_line(FileNotFoundError(2, "No such file or directory", "/data/x.json")) == \
        "/data/x.json: No such file or directory"
    assert one_line(KeyError()) == "KeyError"


def test_user_errors_exit_2_and_bugs_exit_3(capsys, monkeypatch, tmp_path):
    import tempfile

    import sogt.jobs.info as job

    def user_error(root):
        raise SogtError("no such\nroot")

    def bug(root):
        return 1 / 0

    monkeypatch.setattr(job, "info_lines", user_error)
    code, _, err = run_main(capsys, "info")
    assert code == 2 and err == "error: no such\\nroot\n"
    monkeypatch.setattr(job, "info_lines", bug)
    monkeypatch.delenv("SOGT_DEBUG", raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the traceback goes
    code, _, err = run_main(capsys, "info")
    assert code == 3 and len(err.splitlines()) == 1
    assert err.startswith("internal error: ZeroDivisionError: division by zero (traceback in ")
    log = next(tmp_path.glob("sogt-internal-error-*.log"))
    assert str(log) in err and "ZeroDivisionError" in log.read_text() and f"sogt {sogt.__version__}" in log.read_text()


def test_importing_the_shell_loads_no_heavy_library():
    code = ("import sys, sogt.cli; heavy = [m for m in ('torch', 'mitsuba', 'drjit', 'trimesh', 'pybullet') "
            "if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
