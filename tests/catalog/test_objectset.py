"""sogt.catalog.objectset: ObjectSet and loading a BOP models/ folder (ids, models_info read
or computed, units checked against it, --scale)."""

import math

import numpy as np
import pytest
import trimesh

from conftest import LM_K, box_object, cube_object
from sogt.bop.writer import write_models
from sogt.camera import Camera
from sogt.catalog.lookup import load_object_set
from sogt.catalog.objectset import ObjectSet, available_obj_ids, check_scale, load_models_dir
from sogt.errors import SogtError


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # parsed meshes go there


def test_metres_mesh_is_refused_with_scale_hint(tmp_path):
    """A textured OBJ in metres (as YCB's are): refused with the scale that fixes it."""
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


def test_available_obj_ids_from_models_info_else_from_mesh_names(tmp_path, cache):
    write_models(tmp_path, {2: cube_object(2), 10: cube_object(10)})
    (tmp_path / "obj_000033.ply").write_bytes((tmp_path / "obj_000002.ply").read_bytes())  # not listed
    assert available_obj_ids(tmp_path) == [2, 10]
    (tmp_path / "models_info.json").unlink()
    (tmp_path / "obj_000004.obj").write_text("")  # any mesh suffix counts
    (tmp_path / "obj_x.ply").write_text("")  # not a BOP name
    (tmp_path / "readme.txt").write_text("")
    assert available_obj_ids(tmp_path) == [2, 4, 10, 33]
    with pytest.raises(SogtError, match="models folder not found"):
        available_obj_ids(tmp_path / "none")


@pytest.mark.parametrize("scale", [0, -1.0, math.nan, math.inf, "2", None])
def test_check_scale_refuses_what_is_not_a_positive_number(scale):
    with pytest.raises(SogtError, match=r"^--scale must be a positive number, not "):
        check_scale(scale)
    check_scale(1)  # an int is fine
    check_scale(0.001)


def test_a_mesh_disagreeing_with_models_info_gives_the_scale_that_fits(tmp_path, cache):
    """The mesh is 100 mm across and models_info says so: fine at --scale 1, refused at
    --scale 1000 with --scale 1 as the cure; a mesh stored in metres gets --scale 1000."""
    write_models(tmp_path, {1: cube_object(1, side=100.0)})
    assert load_models_dir(tmp_path)[1].diameter == pytest.approx(100.0 * np.sqrt(3))
    with pytest.raises(SogtError, match=r"1e\+05 across at --scale 1000 but models_info says 100 mm.*"
                                        r"pass --scale 1 \(the default\)"):
        load_models_dir(tmp_path, scale=1000.0)
    metres = tmp_path / "metres"
    write_models(metres, {1: cube_object(1, side=100.0)})
    trimesh.creation.box((0.1, 0.1, 0.1)).export(metres / "obj_000001.ply")  # mesh in m, info in mm
    with pytest.raises(SogtError, match=r"wrong units\? pass --scale 1000$"):
        load_models_dir(metres)
    assert np.ptp(load_models_dir(metres, scale=1000.0)[1].vertices, axis=0) == pytest.approx([100.0] * 3)


def test_a_listed_object_without_a_mesh_is_named(tmp_path, cache):
    write_models(tmp_path, {1: cube_object(1), 2: cube_object(2)})
    (tmp_path / "obj_000002.ply").unlink()
    assert load_models_dir(tmp_path, [1]).obj_ids == [1]
    with pytest.raises(SogtError, match=r"no mesh obj_000002\.ply or \.obj in"):
        load_models_dir(tmp_path)


def test_object_set_lookup_camera_and_models_info():
    objset = ObjectSet("s", {3: box_object(3, (60.0, 120.0, 40.0)), 1: cube_object(1)}, K=LM_K, width=64, height=48)
    assert objset.obj_ids == [1, 3]
    assert objset[np.int64(3)] is objset.objects[3] and objset["1"] is objset.objects[1]
    with pytest.raises(SogtError, match=r"unknown obj_id 2 in object set 's' \(known: 1, 3\)"):
        objset[2]
    camera = objset.camera
    assert isinstance(camera, Camera) and camera.K is objset.K and (camera.width, camera.height) == (64, 48)
    info = objset.models_info()
    assert list(info) == ["1", "3"] and info["3"]["size_y"] == 120.0
    with pytest.raises(SogtError, match=r"known: none"):
        ObjectSet("empty", {})[1]
