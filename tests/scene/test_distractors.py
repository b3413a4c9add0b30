"""The distractor pool: broken meshes are never drawn, the same on every machine and shard."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import trimesh

from conftest import ROOT
from sogt.catalog import load_object_set
from sogt.scene.distractors import distractor_pool
from sogt.scene.layout import draw_objects
from sogt.scene.recipe import load_recipe


def _pool_folder(root, broken: set[int], size: int = 6):
    for i in range(size):
        folder = root / f"{i:03d}"
        folder.mkdir(parents=True)
        mesh = trimesh.creation.icosphere(subdivisions=1, radius=1.0 + i)
        text = mesh.export(file_type="obj")
        if i in broken:
            text = "\n".join(("v nan nan nan" if line.startswith("v ") else line) for line in text.splitlines())
        (folder / f"{i:03d}.obj").write_text(text)
    return root


def test_broken_meshes_are_excluded_and_named_once(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    folder = _pool_folder(tmp_path / "pool", broken={2, 4})
    pool = distractor_pool(str(folder))
    assert pool.size == 6 and sorted(pool.broken) == [2, 4]
    assert "NaN" in pool.broken[2]
    warning = pool.warning()
    assert len(warning.splitlines()) == 1 and "002 (" in warning and "004 (" in warning
    draws = [pool.draw(np.random.default_rng([7, k])) for k in range(300)]
    assert set(draws) == {0, 1, 3, 5}
    # The same draws from the cached check, and from an unchecked pool wherever that one
    # did not meet a broken mesh: seeds that never drew one keep their scenes.
    distractor_pool.cache_clear()
    cached = distractor_pool(str(folder))
    assert cached == pool and list((tmp_path / "cache" / "sogt").glob("distractor-pool-*.json"))
    assert cached.warning() is None  # said once per cache of the check, not on every run
    assert [cached.draw(np.random.default_rng([7, k])) for k in range(300)] == draws
    unchecked = replace(pool, broken={})
    for k in range(300):
        first = unchecked.draw(np.random.default_rng([7, k]))
        if first not in pool.broken:
            assert first == draws[k]
    model = cached.load(3, 120.0, np.array([0.5, 0.5, 0.5]))
    assert np.linalg.norm(np.ptp(model.vertices, axis=0)) == pytest.approx(120.0)


def test_a_changed_mesh_is_checked_again(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    folder = _pool_folder(tmp_path / "pool", broken=set())
    assert distractor_pool(str(folder)).broken == {}
    (folder / "001" / "001.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    distractor_pool.cache_clear()
    assert sorted(distractor_pool(str(folder)).broken) == [1]


@pytest.mark.slow
def test_every_drop_of_a_10000_image_plan_draws_usable_assets():
    """pybullet_data's random_urdfs/168 has only NaN vertices; seed 0 drew it in drops 156,
    284 and 330 of the BOP recipe. Every asset of every drop now loads."""
    recipe, objset, pool = load_recipe("bop"), load_object_set("demo"), distractor_pool()
    assert 168 in pool.broken
    unchecked = replace(pool, broken={})
    met = [g for g in range(400)
           if any(s[0] == 168 for s in draw_objects(recipe, objset, np.random.default_rng([0, g]), unchecked)[1])]
    assert met[:1] == [156]
    drawn = {}
    for g in range(10000 // recipe["cameras"]["per_scene"]):
        keys, specs = draw_objects(recipe, objset, np.random.default_rng([0, g]), pool)
        assert set(keys) <= set(objset.objects)
        for spec in specs:
            drawn.setdefault(spec[0], spec)
    assert len(drawn) > 900  # nearly the whole pool, and every one of them loads
    for index, spec in sorted(drawn.items()):
        model = pool.load(*spec)
        assert np.isfinite(model.vertices).all() and model.diameter > 0


@pytest.mark.slow
def test_the_drop_that_drew_the_broken_mesh_renders(tmp_path):
    """The issue's reproduction: drop 156 of `sogt render --objects demo --n 10000` (seed 0)."""
    out = tmp_path / "x"
    cmd = [sys.executable, str(ROOT / "cli.py"), "render", "--objects", "demo", "--n", "3925",
           "--images-per-scene", "25", "--shard", "156/157", "--spp", "1", "--out", str(out),
           "--crop-spp", "1", "--guide-spp", "0", "--no-denoise"]  # the draw, not the sampling, is tested
    env = dict(os.environ, PYTHONPATH=str(ROOT), XDG_CACHE_HOME=str(tmp_path / "cache"))  # a first check
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "random_urdfs/168 (has NaN" in proc.stderr  # named once, as a warning
    assert proc.stderr.count("cannot be used and will never be drawn") == 1
    assert len(list((out / "train_pbr" / "000156" / "rgb").glob("*.jpg"))) == 25
    assert (out / "train_pbr" / "000156" / "scene_gt.json").exists()
