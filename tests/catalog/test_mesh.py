"""sogt.catalog.mesh: loading meshes, wrapping them as ObjectModels in mm (units checked,
frames kept), colours, digests and the on-disk cache of parsed mesh files."""

import numpy as np
import pytest
import trimesh

from conftest import ape_object, scanned_ply
from sogt.bop.writer import write_models
from sogt.catalog.mesh import load_mesh, mesh_arrays, object_from_arrays, object_from_mesh, stored_vertices
from sogt.catalog.models_info import bounding_vertices, hull_vertices
from sogt.catalog.objectset import load_models_dir
from sogt.errors import SogtError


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
    monkeypatch.undo()
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    # Another scale is parsed once, scaled, rounded to the float32 a PLY stores (as every
    # model is) and cached with the hull of those vertices.
    scaled = load_models_dir(tmp_path / "models", [1], scale=1.5)
    assert np.array_equal(scaled[1].vertices, stored_vertices(1.5 * first[1].vertices))
    assert not np.array_equal(scaled[1].vertices, 1.5 * first[1].vertices)
    monkeypatch.setattr(mesh, "load_mesh", lambda *a, **k: pytest.fail("parsed again"))
    again = load_models_dir(tmp_path / "models", [1], scale=1.5)
    assert again[1].digest() == scaled[1].digest() and again[1]._hull is not None
    assert np.array_equal(again[1].hull_vertices, hull_vertices(scaled[1].vertices))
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


def test_object_from_mesh_keeps_the_mesh_frame_and_units():
    """No recentring and no rescaling: an off-centre box in mm stays where it is, and its
    cuboid Ω is the box's own."""
    box = trimesh.creation.box((20.0, 40.0, 60.0))
    box.apply_translation([5.0, -10.0, 30.0])
    obj = object_from_mesh(box, 7)
    np.testing.assert_array_equal(obj.vertices, box.vertices)
    assert obj.vertices.dtype == np.float64 and obj.faces.dtype == np.int64
    np.testing.assert_allclose(obj.box_min, [-5.0, -30.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(obj.box_max, [15.0, 10.0, 60.0], atol=1e-12)
    assert obj.diameter == pytest.approx(np.sqrt(20**2 + 40**2 + 60**2), rel=1e-12)
    assert obj.name == "obj_000007" and obj.vertex_colors is None and obj.texture is None
    assert "symmetries_discrete" not in obj.info  # only asked for with symmetries=True


def test_metres_and_degenerate_meshes_are_refused():
    metres = trimesh.creation.box((0.06, 0.12, 0.04))  # a box in metres: diameter 0.14
    with pytest.raises(SogtError, match=r"object 3 \(box\) looks like it is in metres.*--scale 1000"):
        object_from_mesh(metres, 3, name="box")
    with pytest.raises(SogtError, match=r"in metres \(diameter 0\.14, expected millimetres\)$"):
        object_from_mesh(metres, 3, scale_hint=False)
    point = trimesh.Trimesh(np.zeros((3, 3)), [[0, 1, 2]], process=False)
    with pytest.raises(SogtError, match="degenerate: diameter 0"):
        object_from_mesh(point, 4)


def test_a_given_info_is_used_and_copied():
    """With models_info's entry given, its figures are the object's (as BOP ships them, even
    when not exact), and later changes to the caller's dict do not reach the object."""
    info = {"diameter": 99.0, "min_x": -1.0, "min_y": -2.0, "min_z": -3.0, "size_x": 2.0, "size_y": 4.0, "size_z": 6.0}
    obj = object_from_mesh(trimesh.creation.box((2.0, 4.0, 6.0)), 1, info=info)
    assert obj.diameter == 99.0
    np.testing.assert_array_equal(obj.box_max, [1.0, 2.0, 3.0])
    info["diameter"] = 1.0
    assert obj.diameter == 99.0


def test_digest_follows_geometry_colours_and_info():
    box = trimesh.creation.box((10.0, 10.0, 10.0))
    a, b = object_from_mesh(box, 1), object_from_mesh(box.copy(), 1)
    assert a.digest() == b.digest()
    b.info["diameter"] += 1e-9
    assert a.digest() != b.digest()
    c = object_from_mesh(box.copy(), 1)
    c.vertex_colors = np.ones((len(box.vertices), 3), np.float32)
    assert a.digest() != c.digest()
    d = object_from_mesh(box.copy(), 1)
    d.vertices = d.vertices.astype(np.float32)  # same values, another dtype: another render input
    assert a.digest() != d.digest()


def test_hull_and_bound_vertices_are_models_infos():
    sphere = object_from_mesh(trimesh.creation.icosphere(subdivisions=3, radius=50.0), 2)
    np.testing.assert_array_equal(sphere.hull_vertices, hull_vertices(sphere.vertices))
    np.testing.assert_array_equal(sphere.bound_vertices, bounding_vertices(sphere.hull_vertices))


def test_load_mesh_scales_and_refuses_what_is_not_a_mesh_file(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # mesh_arrays stores there
    path = tmp_path / "box.ply"
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    path.write_bytes(box.export(file_type="ply"))
    np.testing.assert_allclose(load_mesh(path, scale=1000.0).vertices, 1000.0 * box.vertices)
    with pytest.raises(SogtError, match="mesh file not found"):
        load_mesh(tmp_path / "none.ply")
    with pytest.raises(SogtError, match="is a folder, not a mesh"):
        load_mesh(tmp_path)
    arrays = mesh_arrays(path)  # the same arrays, with hull and bound
    np.testing.assert_array_equal(arrays["vertices"], box.vertices)
    np.testing.assert_array_equal(arrays["hull"], hull_vertices(box.vertices))
    tenfold = mesh_arrays(path, scale=10.3)  # the stored (float32) vertices, and their hull
    np.testing.assert_array_equal(tenfold["vertices"], stored_vertices(10.3 * box.vertices))
    np.testing.assert_array_equal(tenfold["hull"], hull_vertices(tenfold["vertices"]))
    with pytest.raises(SogtError, match="mesh file not found"):
        mesh_arrays(tmp_path / "none.ply")


def test_a_model_holds_the_float32_vertices_its_ply_stores_and_the_hull_of_those(tmp_path, real_objects):
    obj = real_objects[1]
    write_models(tmp_path / "models", {1: obj})
    stored = load_models_dir(tmp_path / "models")[1]
    assert np.array_equal(obj.vertices, stored.vertices) and obj.vertices.dtype == np.float64
    assert stored_vertices(obj.vertices) is obj.vertices  # already float32 values: kept as they are
    tilted = obj.vertices * (1 + 1e-9)
    arrays = {"vertices": tilted, "faces": obj.faces, "hull": hull_vertices(tilted)}
    model = object_from_arrays(arrays, 1, info=obj.info)
    assert np.array_equal(model.vertices, tilted.astype(np.float32).astype(np.float64))
    # The hull handed in was of the unrounded vertices: it is found again for the rounded ones.
    assert np.array_equal(model.hull_vertices, hull_vertices(model.vertices))
