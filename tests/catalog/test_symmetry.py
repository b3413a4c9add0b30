"""Symmetries found from the shape: analytic cases, asymmetric real meshes, the demo set."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from conftest import ape_object
from sogt.catalog import load_object_set
from sogt.catalog.models_info import exact_diameter, hull_vertices
from sogt.catalog.symmetry import TOLERANCE, find_symmetries
from sogt.eval.metrics import mssd, symmetry_transformations


def symmetries(mesh: trimesh.Trimesh) -> dict:
    v = np.asarray(mesh.vertices)
    return find_symmetries(v, mesh.faces, exact_diameter(hull_vertices(v)))


def motions(fields: dict) -> list[np.ndarray]:
    return [np.reshape(m, (4, 4)) for m in fields.get("symmetries_discrete", [])]


def test_a_box_has_the_three_half_turns():
    found = symmetries(trimesh.creation.box((60.0, 120.0, 40.0)))
    assert "symmetries_continuous" not in found
    rotations = sorted(tuple(np.round(np.diag(m[:3, :3])).astype(int)) for m in motions(found))
    assert rotations == [(-1, -1, 1), (-1, 1, -1), (1, -1, -1)]
    assert all(np.allclose(m[:3, 3], 0, atol=1e-9) for m in motions(found))


def test_a_cube_has_all_24_rotations():
    assert len(motions(symmetries(trimesh.creation.box((80.0, 80.0, 80.0))))) == 23  # and the identity


def test_a_can_turns_about_its_axis_and_stands_on_either_lid():
    found = symmetries(trimesh.creation.cylinder(radius=40.0, height=100.0, sections=64))
    (axis,) = found["symmetries_continuous"]
    assert np.allclose(np.abs(axis["axis"]), [0, 0, 1]) and np.allclose(axis["offset"], 0, atol=1e-6)
    (flip,) = motions(found)
    assert np.isclose(flip[2, 2], -1.0)  # a half turn about an axis across the can's
    cone = symmetries(trimesh.creation.cone(radius=40.0, height=100.0, sections=64))
    assert len(cone["symmetries_continuous"]) == 1 and "symmetries_discrete" not in cone


def test_an_offset_axis_is_found_with_its_offset():
    can = trimesh.creation.cylinder(radius=40.0, height=100.0, sections=64)
    can.apply_translation([12.0, -7.0, 30.0])
    (axis,) = symmetries(can)["symmetries_continuous"]
    assert np.allclose(axis["offset"][:2], [12.0, -7.0], atol=1e-6)


@pytest.mark.parametrize("obj", ["ape", "duck", "bunny", "teddy"])
def test_scanned_asymmetric_meshes_have_none(obj):
    model = ape_object() if obj == "ape" else next(o for o in load_object_set("demo").objects.values() if o.name == obj)
    assert symmetries(trimesh.Trimesh(model.vertices, model.faces, process=False)) == {}


def test_the_demo_set_lists_its_symmetries():
    info = {o.name: o.info for o in load_object_set("demo").objects.values()}
    assert len(info["torus"]["symmetries_continuous"]) == 1
    assert len(info["soccerball"]["symmetries_continuous"]) == 3  # a sphere: every axis
    assert len(info["lego"]["symmetries_discrete"]) == 3  # a 2x2 brick: quarter turns
    for name in ("duck", "bunny", "teddy"):
        assert not any(k.startswith("symmetries") for k in info[name])


def test_every_found_symmetry_is_one_by_bops_measure():
    """Each found motion moves no surface point farther from the surface than the tolerance
    (measured here with trimesh's exact closest points), and MSSD with the found set scores
    a pose composed with any of them as exact, where MSSD without it does not."""
    mesh = trimesh.creation.cylinder(radius=40.0, height=100.0, sections=64)
    found = symmetries(mesh)
    diameter = exact_diameter(hull_vertices(np.asarray(mesh.vertices)))
    pts = trimesh.sample.sample_surface(mesh, 2000, seed=0)[0]
    syms = symmetry_transformations(found)
    assert len(syms) > 300  # the continuous axis, sampled, times the flip
    R, t = np.eye(3), np.array([0.0, 0.0, 800.0])
    rng = np.random.default_rng(0)
    for Rs, ts in [syms[k] for k in rng.choice(len(syms), 12, replace=False)]:
        _, dist, _ = trimesh.proximity.closest_point(mesh, pts @ Rs.T + ts)
        assert dist.max() <= TOLERANCE * diameter
        assert mssd(R @ Rs, R @ ts + t, R, t, pts, syms) < 1e-6
    flip = motions(found)[0]
    assert mssd(flip[:3, :3], flip[:3, 3] + t, R, t, pts, [(np.eye(3), np.zeros(3))]) > 0.5 * diameter
