"""jobs.info: `sogt info`'s lines name this install's versions and variant, and find a preset's
models under --bop-root or $SOGT_BOP_ROOT and nowhere else."""

import importlib.util

import drjit
import mitsuba
import numpy
import trimesh

import sogt
from sogt.catalog.demo import DEMO_OBJECTS
from sogt.catalog.presets import PRESETS
from sogt.jobs.info import info_lines


def sets(lines) -> dict:
    """{name: its line's text after 'name: '} under 'object sets:'."""
    start = lines.index("object sets:")
    return dict(line.strip().split(": ", 1) for line in lines[start + 1:])


def test_versions_variant_and_the_embedded_set(tmp_path):
    lines = info_lines(str(tmp_path))
    assert lines[0] == f"sogt {sogt.__version__}"
    assert lines[1] == (f"mitsuba {mitsuba.__version__}, drjit {drjit.__version__}, numpy {numpy.__version__}, "
                        f"trimesh {trimesh.__version__}")
    variant = lines[2].removeprefix("variant: ").split(" (")[0]  # scalar adds what it cannot do
    assert variant in mitsuba.variants() and variant == mitsuba.variant()
    assert lines[4] in ("GPU: yes", "GPU: no")
    assert sets(lines)["demo"] == f"{len(DEMO_OBJECTS)} objects (embedded, from pybullet_data)"


def test_a_preset_is_found_only_where_its_models_are(tmp_path, monkeypatch):
    (tmp_path / "lmo" / "models").mkdir(parents=True)
    (tmp_path / "lm").mkdir()  # a dataset folder without models/ is not found
    monkeypatch.delenv("SOGT_BOP_ROOT", raising=False)
    found = sets(info_lines(str(tmp_path)))
    assert found["lmo"] == f"{len(PRESETS['lmo'].obj_ids)} objects, found at {tmp_path / 'lmo' / 'models'}"
    missing = "models not found (--bop-root or SOGT_BOP_ROOT)"
    assert found["lm"] == f"{len(PRESETS['lm'].obj_ids)} objects, {missing}"
    assert found["ycbv"] == f"{len(PRESETS['ycbv'].obj_ids)} objects, {missing}"
    assert set(found) == {"demo", *PRESETS}
    # Without --bop-root, $SOGT_BOP_ROOT; without either, nothing is found.
    monkeypatch.setenv("SOGT_BOP_ROOT", str(tmp_path))
    assert sets(info_lines())["lmo"].endswith(f"found at {tmp_path / 'lmo' / 'models'}")
    monkeypatch.delenv("SOGT_BOP_ROOT")
    assert all(v.endswith(missing) for k, v in sets(info_lines()).items() if k != "demo")


def test_the_trainer_line(monkeypatch, tmp_path):
    line = next(x for x in info_lines(str(tmp_path)) if x.startswith("trainer: "))
    if importlib.util.find_spec("torch") is not None:
        import torch
        import torchvision

        assert line.startswith(f"trainer: torch {torch.__version__}, torchvision {torchvision.__version__}, device ")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))
    line = next(x for x in info_lines(str(tmp_path)) if x.startswith("trainer: "))
    assert line == "trainer: not installed (pip install 'sogt[train]')"
