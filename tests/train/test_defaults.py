"""train.defaults: each preset's lr, batch and augmentation strength by run length, and that
the module (which the CLI's help reads) loads without torch."""

import subprocess
import sys

import pytest

from conftest import ROOT
from sogt.train.defaults import (DEFAULT_EROSION, DEFAULT_LOSS_MASK, DEFAULT_MASK_LOSS, EROSIONS, LOSS_MASKS,
                                 MASK_LOSSES, TRAIN_DEFAULTS, PresetDefaults, augment_strength, jitter_strength,
                                 ramped_strength)


@pytest.mark.parametrize("steps", [0, 1, 1500, 20000, 39999, 40000, 40001, 10**6])
def test_cpu_mini_augmentation_grows_with_the_run_up_to_full(steps):
    assert augment_strength("cpu-mini", steps) == min(1.0, steps / 40000)
    assert augment_strength("full", steps) == 1.0  # the reference's at any length


def test_cpu_mini_lr_drops_beyond_1500_steps():
    mini = TRAIN_DEFAULTS["cpu-mini"]
    assert [mini.lr_for(s) for s in (1, 1500, 1501, 5000, 80000)] == [1e-2, 1e-2, 2e-3, 2e-3, 2e-3]
    assert mini.batch == 16
    full = TRAIN_DEFAULTS["full"]
    assert {full.lr_for(s) for s in (1, 6001, 10**6)} == {1e-4} and full.batch == 24


def test_a_preset_without_a_long_lr_keeps_its_lr_and_augments_fully():
    d = PresetDefaults(lr=0.5, batch=2, long_run=10)  # lr_long unset: long_run is ignored
    assert d.lr_for(11) == 0.5 and d.lr_for(10**9) == 0.5
    assert PresetDefaults(lr=0.5, batch=2, lr_long=0.1, long_run=10).lr_for(11) == 0.1


def test_cpu_mini_takes_so_poses_dz_from_5000_steps():
    """δz at out_res from the run length where it was measured better (5,000 steps on the duck
    set), SITE_RES below it; full's out_res is 64 anyway, so it never switches."""
    mini, full = TRAIN_DEFAULTS["cpu-mini"], TRAIN_DEFAULTS["full"]
    assert [mini.site_at_out_res(s) for s in (0, 300, 1500, 4999, 5000, 40000)] == [False] * 4 + [True] * 2
    assert not any(full.site_at_out_res(s) for s in (1, 5000, 10**6))
    assert not PresetDefaults(lr=0.5, batch=2).site_at_out_res(10**9)


def test_an_unknown_preset_is_a_key_error():
    with pytest.raises(KeyError):
        augment_strength("gpu-maxi", 100)


def test_the_loss_mask_default_is_a_choice():
    assert DEFAULT_LOSS_MASK in LOSS_MASKS and set(LOSS_MASKS) == {"visible", "full"}


def test_the_mask_defaults_are_so_poses():
    """The A/Bs on the duck set were level or better for SO-Pose's erosion and mask term."""
    assert (DEFAULT_LOSS_MASK, DEFAULT_EROSION, DEFAULT_MASK_LOSS) == ("full", "image", "l1")
    assert DEFAULT_EROSION in EROSIONS and DEFAULT_MASK_LOSS in MASK_LOSSES


def test_it_loads_without_torch():
    code = ("import sys; import sogt.train.defaults; "
            "sys.exit(1 if any(m == 'torch' or m.startswith('torch.') for m in sys.modules) else 0)")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


@pytest.mark.parametrize("steps", [1, 1500, 5000, 16000, 40000, 10**6])
def test_cpu_mini_jitter_never_falls_below_its_floor(steps):
    floor = TRAIN_DEFAULTS["cpu-mini"].jitter_floor
    assert floor == pytest.approx(0.1 / 0.25)  # sogt eval's BOX_NOISE over DZI's shift ratio
    assert jitter_strength("cpu-mini", steps) == max(floor, min(1.0, steps / 40000))
    assert jitter_strength("full", steps) == 1.0


def test_the_jitter_floor_covers_sogt_evals_box_noise():
    from sogt.gt.dzi import DZI_SCALE_RATIO, DZI_SHIFT_RATIO

    pytest.importorskip("torch")  # eval.predict imports it
    from sogt.eval.predict import BOX_NOISE

    floor = TRAIN_DEFAULTS["cpu-mini"].jitter_floor
    assert floor * DZI_SHIFT_RATIO >= BOX_NOISE - 1e-12 and floor * DZI_SCALE_RATIO >= BOX_NOISE - 1e-12


def test_the_ramp_rises_linearly_to_the_strength_and_stays_there():
    assert [ramped_strength(0.8, 1000, s) for s in (0, 250, 500, 1000, 5000)] == [0.0, 0.2, 0.4, 0.8, 0.8]
    assert ramped_strength(0.8, 0, 0) == ramped_strength(0.8, 0, 7) == 0.8  # no ramp: full from the first step
