"""Catalog: exact diameters, models_info, units, presets, the demo set."""


import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import pdist

from conftest import ape_object, scanned_ply
from sogt.catalog import PRESETS, compute_models_info, load_models_dir, load_object_set
from sogt.errors import SogtError
from sogt.bop.writer import write_models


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


def test_metres_mesh_is_refused_with_scale_hint(tmp_path):
    """A textured OBJ in metres (as YCB's are): refused with the scale that fixes it."""
    from sogt.catalog import load_object_set

    duck = load_object_set("demo")[1]
    models = tmp_path / "models"
    models.mkdir()
    trimesh.Trimesh(duck.vertices / 1000.0, duck.faces, process=False).export(models / "obj_000001.obj")
    with pytest.raises(SogtError, match=r"metres.*--scale 1000"):
        load_models_dir(models)
    objset = load_models_dir(models, scale=1000.0)
    assert objset[1].diameter == pytest.approx(duck.diameter, rel=1e-6)


def test_models_info_is_read_when_present(tmp_path, analytic_objects):
    write_models(tmp_path, analytic_objects.objects)
    given = load_models_dir(tmp_path)
    assert not given.info_computed
    (tmp_path / "models_info.json").unlink()
    computed = load_models_dir(tmp_path)
    assert computed.info_computed
    for i in given.obj_ids:
        assert computed[i].diameter == pytest.approx(given[i].diameter, rel=1e-6)


def test_unknown_obj_id(tmp_path, analytic_objects):
    write_models(tmp_path, analytic_objects.objects)
    with pytest.raises(SogtError, match="unknown obj_id 9"):
        load_models_dir(tmp_path, [1, 9])
    with pytest.raises(SogtError, match="unknown obj_id 9"):
        load_models_dir(tmp_path)[9]


def test_preset_without_models_says_what_to_download(monkeypatch, tmp_path):
    monkeypatch.delenv("SOGT_BOP_ROOT", raising=False)
    with pytest.raises(SogtError, match=r"lmo_models.zip.*bop.felk.cvut.cz"):
        load_object_set("lmo")
    with pytest.raises(SogtError, match="lmo_models.zip"):
        load_object_set("lmo", bop_root=tmp_path)


def test_lmo_preset_on_a_bop_models_folder(monkeypatch, tmp_path, real_objects):
    write_models(tmp_path / "lmo" / "models", real_objects.objects)
    monkeypatch.setenv("SOGT_BOP_ROOT", str(tmp_path))
    objset = load_object_set("lmo", obj_ids=[1, 5])
    assert objset.obj_ids == [1, 5]
    assert objset[1].name == "ape" and objset[5].name == "can"
    assert objset.K[0, 0] == PRESETS["lmo"].K[0][0] and (objset.width, objset.height) == (640, 480)
    assert objset.symmetric_ids == (10, 11)
    with pytest.raises(SogtError, match="unknown obj_id 2 for preset lmo"):
        load_object_set("lmo", obj_ids=[2])


def test_uchar_vertex_colours_become_floats(tmp_path):
    ape = ape_object()
    assert ape.vertex_colors.dtype == np.float32
    assert 0.0 <= ape.vertex_colors.min() and ape.vertex_colors.max() <= 1.0
    assert ape.vertex_colors.max() > 0.2
    text = scanned_ply(tmp_path / "s.ply").read_text()
    assert "property uchar red" in text  # the trait under test is in the file


@pytest.mark.parametrize("content, message", [
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", "cannot read mesh|no triangles"),
    (b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n"
     b"element face 0\nproperty list uchar int vertex_indices\nend_header\n", "no triangles"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\nnan 1 0\n0 1 1\n3 0 1 2\n", "NaN"),
])
def test_bad_meshes(tmp_path, content, message):
    path = tmp_path / "obj_000001.ply"
    path.write_bytes(content)
    with pytest.raises(SogtError, match=message):
        load_models_dir(tmp_path)


def test_a_models_folder_read_again_comes_from_the_cache_alike(tmp_path, monkeypatch, real_objects):
    """A second read of the same files takes the cached arrays (no trimesh) and gives the
    same objects, bit for bit; a changed texture beside a mesh is read afresh."""
    import sogt.catalog.mesh as mesh

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    write_models(tmp_path / "models", real_objects.objects)
    first = load_models_dir(tmp_path / "models", scale=1.0)
    parsed = []
    monkeypatch.setattr(mesh, "load_mesh", lambda *a, **k: parsed.append(a) or pytest.fail("parsed again"))
    again = load_models_dir(tmp_path / "models")
    assert not parsed
    for obj_id, obj in first.objects.items():
        other = again[obj_id]
        assert obj.digest() == other.digest()
        assert np.array_equal(obj.hull_vertices, other.hull_vertices)
        assert np.array_equal(obj.bound_vertices, other.bound_vertices)
    scaled = load_models_dir(tmp_path / "models", scale=1.5)  # the cache holds unscaled arrays
    assert np.array_equal(scaled[1].vertices, 1.5 * first[1].vertices)
    monkeypatch.undo()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    sibling = tmp_path / "models" / "obj_000001.png"
    sibling.write_bytes(b"a texture that was not there")
    assert mesh.mesh_files_digest(tmp_path / "models" / "obj_000001.ply") != mesh.mesh_files_digest(
        tmp_path / "models" / "obj_000005.ply")
    calls = []
    original = mesh.load_mesh
    monkeypatch.setattr(mesh, "load_mesh", lambda *a, **k: calls.append(a) or original(*a, **k))
    load_models_dir(tmp_path / "models", [1])
    assert len(calls) == 1
