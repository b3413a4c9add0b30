"""sogt.catalog.lookup: resolving 'demo', a preset under the BOP root, or a models folder."""

import numpy as np
import pytest

from conftest import cube_object
from sogt.bop.writer import write_models
from sogt.catalog.lookup import bop_root_from, load_object_set
from sogt.catalog.presets import PRESETS
from sogt.errors import SogtError


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))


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


def test_bop_root_argument_beats_the_environment(monkeypatch):
    monkeypatch.setenv("SOGT_BOP_ROOT", "/from/env")
    assert bop_root_from("/given") == "/given"
    assert bop_root_from(None) == "/from/env"
    monkeypatch.setenv("SOGT_BOP_ROOT", "")
    assert bop_root_from(None) is None


def test_a_preset_takes_only_its_own_objects_from_a_fuller_folder(tmp_path, cache):
    """lmo_models.zip ships all 15 LM objects: the lmo preset keeps those of LM-O (1 and 5
    here, not 2), named and with the dataset's camera."""
    write_models(tmp_path / "lmo" / "models", {i: cube_object(i) for i in (1, 2, 5)})
    objset = load_object_set("lmo", bop_root=tmp_path)
    assert objset.obj_ids == [1, 5] and objset.name == "lmo"
    assert [objset[i].name for i in objset.obj_ids] == ["ape", "can"]
    np.testing.assert_array_equal(objset.K, PRESETS["lmo"].K_array)
    only_lm = tmp_path / "other"
    write_models(only_lm / "lmo" / "models", {2: cube_object(2), 3: cube_object(3)})
    with pytest.raises(SogtError, match=r"holds none of lmo's objects: download lmo_models\.zip"):
        load_object_set("lmo", bop_root=only_lm)


def test_a_models_folder_by_path_and_unknown_names(tmp_path, cache):
    folder = tmp_path / "mine"
    write_models(folder, {4: cube_object(4), 7: cube_object(7)})
    objset = load_object_set(str(folder), obj_ids=[7])
    assert objset.name == "mine" and objset.obj_ids == [7] and objset.K is None  # no camera of its own
    with pytest.raises(SogtError, match=r"^unknown object set 'lnmo': use demo, lm, lmo, ycbv or a models folder$"):
        load_object_set("lnmo")
    with pytest.raises(SogtError, match="--scale must be a positive number"):
        load_object_set("demo", scale=0)


def test_demo_with_obj_ids_keeps_only_those():
    objset = load_object_set("demo", obj_ids=[2, 1])
    assert objset.obj_ids == [1, 2]
    with pytest.raises(SogtError, match="unknown obj_id 3"):
        objset[3]
