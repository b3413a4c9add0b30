"""sogt.catalog.demo: the embedded default set, from pybullet_data's meshes, with no download."""

import numpy as np
import pytest

from sogt.catalog.demo import DEMO_OBJECTS, demo_object_set
from sogt.catalog.lookup import load_object_set
from sogt.catalog.presets import PRESETS


def test_the_demo_set_is_its_table_in_bops_frame_and_units():
    objset = load_object_set("demo")
    assert objset.obj_ids == [row[0] for row in DEMO_OBJECTS]
    for obj_id, name, rel, diameter, _ in DEMO_OBJECTS:
        obj = objset.objects[obj_id]
        assert obj.name == name and obj.source == f"pybullet_data/{rel}"
        # Scaled to its table's diameter (mm), to the precision of the float32 vertices its PLY stores.
        assert obj.diameter == pytest.approx(diameter, rel=1e-7)
        assert np.allclose(obj.box_min + obj.box_max, 0, atol=1e-6)  # BOP: the bbox centred on the origin
        assert obj.vertex_colors is not None or obj.texture is not None
    lm = PRESETS["lm"]
    assert np.array_equal(objset.K, lm.K_array) and (objset.width, objset.height) == (lm.width, lm.height)


def test_the_demo_set_is_the_same_on_every_load():
    a, b = demo_object_set(), demo_object_set()
    assert {i: m.digest() for i, m in a.objects.items()} == {i: m.digest() for i, m in b.objects.items()}
