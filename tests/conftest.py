"""Shared fixtures: analytic meshes, the shared real meshes, small BOP datasets."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sogt.catalog.mesh import object_from_mesh
from sogt.catalog.objectset import ObjectSet
from sogt.catalog.presets import PRESETS

ROOT = Path(__file__).resolve().parents[1]
SHARED_MESHES = ROOT.parent / "shared" / "meshes"
LM_K = PRESETS["lm"].K_array


def cube_object(obj_id=1, side=100.0):
    return object_from_mesh(trimesh.creation.box((side, side, side)), obj_id, name="cube")


def box_object(obj_id, extents):
    return object_from_mesh(trimesh.creation.box(extents), obj_id, name="box")


def sphere_object(obj_id=2, radius=50.0, subdivisions=4):
    return object_from_mesh(trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius), obj_id, name="sphere")


def analytic_set() -> ObjectSet:
    objects = {1: cube_object(1), 2: sphere_object(2), 3: box_object(3, (60.0, 120.0, 40.0))}
    return ObjectSet("analytic", objects, K=LM_K.copy(), width=640, height=480)


@pytest.fixture(scope="session")
def analytic_objects() -> ObjectSet:
    return analytic_set()


def shared_or_skip(rel: str) -> Path:
    path = SHARED_MESHES / rel
    if not path.exists():
        pytest.skip(f"shared test meshes absent ({path})")
    return path


def ape_object(obj_id=1):
    """LINEMOD ape recentred on its bbox centre (the BOP frame)."""
    from sogt.catalog.mesh import load_mesh

    mesh = load_mesh(shared_or_skip("linemod_ape/ape.ply"))
    v = np.asarray(mesh.vertices)
    mesh.vertices = v - (v.min(axis=0) + v.max(axis=0)) / 2
    return object_from_mesh(mesh, obj_id, name="ape")


@pytest.fixture(scope="session")
def real_objects() -> ObjectSet:
    """LMO-style set from the shared meshes: ape as obj 1, YCB-V can and box as obj 5 and 6."""
    from sogt.catalog.mesh import load_mesh

    objects = {1: ape_object(1)}
    for obj_id, rel in ((5, "ycbv_bop/obj_000001.ply"), (6, "ycbv_bop/obj_000002.ply")):
        objects[obj_id] = object_from_mesh(load_mesh(shared_or_skip(rel)), obj_id)
    return ObjectSet("real", objects, K=LM_K.copy(), width=640, height=480)


# Small, fast scenes: a handful of objects, short physics, 2 views per drop and per folder.
FAST = {"objects.targets": [3, 5], "objects.distractors": [1, 2], "physics.max_seconds": 1.0,
        "cameras.per_scene": 2, "render.spp": 2}


def render(out, **kw):
    from sogt.jobs.render import run_render

    args = dict(n=4, seed=3, fmt="both", layout="both", show_progress=False, recipe_overrides=FAST,
                images_per_scene=2)
    args.update(kw)
    return run_render(out, **args)


@pytest.fixture(scope="session")
def rendered(tmp_path_factory):
    """4 rendered demo images in 2 scene folders, BOP + shards, both target layouts. Read only."""
    out = tmp_path_factory.mktemp("render") / "base"
    assert render(out).images == 4
    return out


def another_cpu() -> dict:
    """Environment variables under which numpy and OpenBLAS compute as on an older CPU: the
    OpenBLAS kernels of another core type, and none of numpy's CPU-specific loops."""
    core = {"x86_64": "Nehalem", "AMD64": "Nehalem", "aarch64": "ARMV8"}.get(platform.machine())
    if core is None:
        pytest.skip(f"no known OpenBLAS core type for {platform.machine()}")
    try:
        from numpy._core import _multiarray_umath as umath
    except ImportError:  # numpy 1.x
        from numpy.core import _multiarray_umath as umath
    features = [f for f in umath.__cpu_dispatch__ if umath.__cpu_features__.get(f)]
    return {"OPENBLAS_CORETYPE": core, "NPY_DISABLE_CPU_FEATURES": " ".join(features)}
