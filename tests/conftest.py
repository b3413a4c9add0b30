"""Shared fixtures: analytic meshes, real scanned meshes (from pybullet_data, which sogt
depends on: the tests need nothing outside the repository), small BOP datasets."""

from __future__ import annotations

import multiprocessing
import platform
import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sogt.catalog.mesh import object_from_mesh
from sogt.catalog.objectset import ObjectSet
from sogt.catalog.presets import PRESETS

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"  # on sys.path (pytest's pythonpath): conftest, reference, killpoints
LM_K = PRESETS["lm"].K_array


def digest(root: Path) -> dict:
    """{relative path: sha256} of every file under root."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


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


def scanned_ply(path: Path) -> Path:
    """A real scanned mesh (pybullet_data's teddy, 180 mm) written as a BOP-style ASCII PLY
    with the traits of LINEMOD's models that once broke sogt: uchar vertex colours, half of
    the stored vertex normals pointing inwards, and an origin 40 mm off the bbox centre."""
    from sogt.catalog import load_object_set

    teddy = load_object_set("demo")[3]
    mesh = trimesh.Trimesh(teddy.vertices + np.array([4.5, 4.6, -40.0]), teddy.faces, process=False)
    normals = np.array(mesh.vertex_normals)
    normals[::2] *= -1
    rgb = np.round(teddy.vertex_colors * 255).astype(np.uint8)
    lines = ["ply", "format ascii 1.0", f"element vertex {len(mesh.vertices)}"]
    lines += [f"property float {a}" for a in ("x", "y", "z", "nx", "ny", "nz")]
    lines += [f"property uchar {c}" for c in ("red", "green", "blue")]
    lines += [f"element face {len(mesh.faces)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{x:.6f}" for x in (*p, *n)) + " " + " ".join(map(str, c))
              for p, n, c in zip(mesh.vertices, normals, rgb)]
    lines += ["3 " + " ".join(map(str, f)) for f in mesh.faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def ape_object(obj_id=1, folder: Path | None = None):
    """The scanned teddy of `scanned_ply`, read back and recentred on its bbox (the BOP frame),
    standing in for the LINEMOD ape."""
    import tempfile

    from sogt.catalog.mesh import load_mesh

    with tempfile.TemporaryDirectory() as tmp:
        mesh = load_mesh(scanned_ply(Path(folder or tmp) / "scanned.ply"))
    v = np.asarray(mesh.vertices)
    mesh.vertices = v - (v.min(axis=0) + v.max(axis=0)) / 2
    return object_from_mesh(mesh, obj_id, name="ape")


@pytest.fixture(scope="session")
def real_objects() -> ObjectSet:
    """An LMO-style set of real scanned meshes: the teddy PLY of `ape_object` as obj 1, and
    pybullet_data's textured duck and the bunny as obj 5 and 6, in mm and the BOP frame."""
    from dataclasses import replace

    from sogt.catalog import load_object_set

    demo = load_object_set("demo")
    objects = {1: ape_object(1), 5: replace(demo[1], obj_id=5), 6: replace(demo[2], obj_id=6)}
    return ObjectSet("real", objects, K=LM_K.copy(), width=640, height=480)


# Small, fast scenes: a handful of objects, short physics, 2 views per drop and per folder.
FAST = {"objects.targets": [3, 5], "objects.distractors": [1, 2], "physics.max_seconds": 1.0,
        "cameras.per_scene": 2, "render.crop_spp": 2, "render.guide_spp": 1, "render.denoise_quality": "fast"}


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


def pytest_sessionfinish(session, exitstatus):
    """Child processes still alive once the tests are done are a leak, and multiprocessing's
    exit would wait for them (it did for a DataLoader worker, without end): fail and kill them."""
    left = multiprocessing.active_children()
    if left:
        for process in left:
            process.kill()
            process.join(10)
        names = ", ".join(f"{p.name} (pid {p.pid})" for p in left)
        print(f"\nchild processes left alive by the tests, now killed: {names}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
