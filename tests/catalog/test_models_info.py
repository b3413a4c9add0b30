"""sogt.catalog.models_info: exact diameters, the cuboid Ω, hulls and bounding polytopes,
and reading models_info.json, against brute force and analytic shapes."""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist

from conftest import ape_object
from sogt.catalog.models_info import (bounding_vertices, compute_models_info, exact_diameter, hull_vertices,
                                      read_models_info)
from sogt.errors import SogtError


def test_box_diameter_is_the_space_diagonal():
    info = compute_models_info(trimesh.creation.box((10.0, 20.0, 30.0)).vertices)
    assert info["diameter"] == pytest.approx(np.sqrt(10**2 + 20**2 + 30**2), rel=1e-12)
    assert (info["min_x"], info["size_y"]) == (-5.0, 20.0)


def test_diameter_equals_brute_force_over_all_vertices():
    ape = ape_object()
    assert ape.diameter == pytest.approx(pdist(ape.vertices).max(), rel=1e-12)
    assert ape.diameter == pytest.approx(180.0, rel=1e-6)  # the demo teddy's, to the PLY's 6 decimals


def test_diameter_is_not_a_bbox_estimate():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    info = compute_models_info(sphere.vertices)
    bbox_diag = np.linalg.norm(np.ptp(sphere.vertices, axis=0))
    assert info["diameter"] == pytest.approx(pdist(sphere.vertices).max(), rel=1e-12)
    assert info["diameter"] < 0.9 * bbox_diag


def test_can_diameter_is_the_diagonal_of_its_side():
    """A can of many vertices (like YCB-V's master chef can): its diameter is the distance
    between opposite rim points of its two lids, exactly."""
    can = trimesh.creation.cylinder(radius=51.0, height=139.0, sections=256)
    assert compute_models_info(can.vertices)["diameter"] == pytest.approx(np.hypot(102.0, 139.0), rel=1e-12)


def test_an_off_centre_box_has_the_brute_force_cuboid_and_diameter():
    """BOP's fields of a box moved off the origin and rotated: min_* and size_* are the
    vertices' own minima and extents, the diameter their largest pairwise distance."""
    box = trimesh.creation.box((30.0, 50.0, 70.0))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.3, [1, 2, 3]))
    box.apply_translation([12.0, -40.0, 7.5])
    v = np.asarray(box.vertices)
    info = compute_models_info(v)
    assert set(info) == {"diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z"}
    np.testing.assert_allclose([info["min_x"], info["min_y"], info["min_z"]], v.min(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose([info["size_x"], info["size_y"], info["size_z"]], np.ptp(v, axis=0), atol=1e-12)
    assert info["diameter"] == pytest.approx(np.sqrt(30**2 + 50**2 + 70**2), rel=1e-12)  # rigid: unchanged
    assert all(isinstance(x, float) for x in info.values())  # JSON-ready, not numpy scalars


@pytest.mark.parametrize("chunk", [1, 7, 50, 1024])
def test_exact_diameter_covers_pairs_across_chunks(chunk):
    """The farthest pair lies in different chunks (first and last point): every chunk size finds it."""
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(50, 3))
    pts[0], pts[-1] = (-20.0, 0.0, 0.0), (20.0, 1.0, 0.0)
    assert exact_diameter(pts, chunk=chunk) == pdist(pts).max()
    assert exact_diameter(pts[:1]) == 0.0


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")  # trimesh, on the flat set
def test_hull_vertices_drop_the_inside_and_keep_degenerate_sets_whole():
    corners = np.asarray(trimesh.creation.box((2.0, 4.0, 6.0)).vertices)
    inside = np.random.default_rng(0).uniform(-0.9, 0.9, size=(40, 3))
    hull = hull_vertices(np.vstack([inside, corners]))
    assert sorted(map(tuple, hull)) == sorted(map(tuple, corners))
    line = np.c_[np.arange(4.0), np.zeros(4), np.zeros(4)]  # no 3D hull at all: every point
    np.testing.assert_array_equal(hull_vertices(line), line)
    # A flat set may come back as its outline; what matters is that it keeps the diameter.
    flat = np.c_[np.random.default_rng(1).normal(size=(10, 2)), np.zeros(10)]
    outline = hull_vertices(flat)
    assert set(map(tuple, outline)) <= set(map(tuple, flat))
    assert exact_diameter(outline) == pdist(flat).max()


def test_bounding_vertices_contain_the_hull_and_touch_it_on_every_dop_direction():
    hull = hull_vertices(trimesh.creation.icosphere(subdivisions=3, radius=50.0).vertices)
    assert len(hull) > 64
    corners = bounding_vertices(hull)
    assert len(corners) <= 48
    planes = ConvexHull(corners).equations  # n·x + d <= 0 inside
    assert (hull @ planes[:, :3].T + planes[:, 3]).max() <= 1e-9
    # Tight: along each of the 26 directions the polytope reaches no farther than the hull.
    dirs = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)])
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    centre = hull.mean(axis=0)
    np.testing.assert_allclose(((corners - centre) @ dirs.T).max(axis=0), ((hull - centre) @ dirs.T).max(axis=0),
                               atol=1e-9)
    few = hull[:20]
    assert bounding_vertices(few) is few  # a small hull is its own bound


def test_read_models_info_keys_by_int_and_keeps_entries_as_given(tmp_path):
    entry = {"diameter": 10.5, "min_x": -1, "min_y": -2, "min_z": -3, "size_x": 2, "size_y": 4, "size_z": 6,
             "extra_key": "kept"}
    path = tmp_path / "models_info.json"
    path.write_text(json.dumps({"3": entry, "12": {**entry, "diameter": 7.0}}))
    infos = read_models_info(path)
    assert sorted(infos) == [3, 12]
    assert infos[3] == entry and infos[12]["diameter"] == 7.0


@pytest.mark.parametrize("change, field", [({"diameter": 0.0}, "diameter"), ({"size_y": -1.0}, "size_y"),
                                           ({"min_z": None}, "min_z")])
def test_read_models_info_refuses_a_bad_entry_naming_obj_and_field(tmp_path, change, field):
    entry = {"diameter": 10.0, "min_x": -1, "min_y": -2, "min_z": -3, "size_x": 2, "size_y": 4, "size_z": 6}
    path = tmp_path / "models_info.json"
    path.write_text(json.dumps({"1": entry, "5": {**entry, **change}}))
    with pytest.raises(SogtError, match=rf"obj 5 {field}") as err:
        read_models_info(path)
    assert "\n" not in str(err.value)


def test_models_info_with_faces_adds_the_box_symmetries_and_caches_them(tmp_path, monkeypatch):
    import sogt.catalog.symmetry as symmetry

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    box = trimesh.creation.box((60.0, 120.0, 40.0))
    info = compute_models_info(box.vertices, box.faces)
    assert len(info["symmetries_discrete"]) == 3 and "symmetries_continuous" not in info
    monkeypatch.setattr(symmetry, "find_symmetries", lambda *a: pytest.fail("computed again"))
    assert compute_models_info(box.vertices, box.faces) == info
