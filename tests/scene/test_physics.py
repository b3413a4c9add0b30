"""scene.physics: a pybullet drop ends at rest on the floor, the same from the same seed in a
forked child as in this process; upright placements stand on the floor without overlapping."""

import numpy as np
import pytest

from conftest import box_object, cube_object, sphere_object
from sogt.scene.physics import MM, drop, simulate_drop, upright

AREA, HEIGHT, ROOM = (-150.0, 150.0), (50.0, 250.0), 600.0
# pybullet keeps convex hulls about a collision margin (~1 mm) off what they rest on.
MARGIN_MM = 3.0


def world(obj, pose):
    R, t = pose
    return obj.vertices @ R.T + t


def objects():
    return [cube_object(1, 60.0), box_object(3, (60.0, 120.0, 40.0)), cube_object(4, 40.0)]


def test_a_drop_settles_on_the_floor_inside_the_room():
    objs = objects()
    poses, seconds = drop(objs, np.random.default_rng(1), AREA, HEIGHT, ROOM, max_seconds=3.0)
    assert 0 < seconds < 3.0  # settled before the limit
    for obj, (R, t) in zip(objs, poses):
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        pts = world(obj, (R, t))
        assert -0.5 <= pts[:, 2].min() <= MARGIN_MM  # on the floor, not in it nor floating
        assert np.abs(pts[:, :2]).max() < ROOM


def test_a_cube_comes_to_rest_on_a_face():
    """A cube resting on the floor has one model axis vertical and its centre half a side up.
    (pybullet's rolling friction can hold one dropped within about a degree of balance on a
    corner, as default_rng(7) does: rare, about one drop in a thousand.)"""
    cube = cube_object(1, 60.0)
    (R, t), = drop([cube], np.random.default_rng(1), AREA, HEIGHT, ROOM, max_seconds=3.0)[0]
    assert np.abs(R[2]).max() == pytest.approx(1.0, abs=1e-3)
    assert 30.0 - 0.5 <= t[2] <= 30.0 + MARGIN_MM


def test_same_seed_same_poses_in_the_child_and_here():
    """drop forks a child per drop; its poses equal simulate_drop's run in this process from
    the seed drop draws, and a second drop from the same generator state repeats them."""
    objs = objects()
    a, sa = drop(objs, np.random.default_rng(5), AREA, HEIGHT, ROOM, 2.0)
    b, sb = drop(objs, np.random.default_rng(5), AREA, HEIGHT, ROOM, 2.0)
    seed = int(np.random.default_rng(5).integers(2**63))
    here, sh = simulate_drop([o.hull_vertices * MM for o in objs], seed, AREA, HEIGHT, ROOM, 2.0, 0.005)
    assert sa == sb == sh
    for (Ra, ta), (Rb, tb), (Rh, th) in zip(a, b, here):
        assert np.array_equal(Ra, Rb) and np.array_equal(ta, tb)
        assert np.array_equal(Ra, Rh) and np.array_equal(ta, th)
    other, _ = drop(objs, np.random.default_rng(6), AREA, HEIGHT, ROOM, 2.0)
    assert not np.allclose(other[0][1], a[0][1])


def test_an_error_in_the_child_reaches_the_caller():
    """A hull pybullet cannot take (here: not (H, 3) points) raises in the parent, not a hang."""
    class Flat:
        hull_vertices = np.zeros((4, 2))  # no z column: the child fails building the drop

    with pytest.raises(Exception, match="createCollisionShape failed"):  # pybullet's own error, re-raised here
        drop([Flat()], np.random.default_rng(0), AREA, HEIGHT, ROOM, 0.1)


def test_upright_stands_each_object_on_its_base_with_a_yaw():
    objs = [cube_object(1, 60.0), sphere_object(2, 30.0, 2), box_object(3, (60.0, 120.0, 40.0))]
    poses = upright(objs, np.random.default_rng(2), (-300.0, 300.0))
    footprints = []
    for obj, (R, t) in zip(objs, poses):
        np.testing.assert_allclose(R[2], [0.0, 0.0, 1.0], atol=1e-12)  # a rotation about z only
        np.testing.assert_allclose(R[:, 2], [0.0, 0.0, 1.0], atol=1e-12)
        assert world(obj, (R, t))[:, 2].min() == pytest.approx(0.0, abs=1e-9)
        assert -300.0 <= t[0] <= 300.0 and -300.0 <= t[1] <= 300.0
        footprints.append((t[:2], np.linalg.norm(obj.vertices[:, :2], axis=1).max()))
    # Three small footprints in a 600 mm square: room for all, so none overlap.
    for i in range(3):
        for j in range(i):
            assert np.linalg.norm(footprints[i][0] - footprints[j][0]) > footprints[i][1] + footprints[j][1]


def test_upright_is_seeded():
    objs = objects()
    a = upright(objs, np.random.default_rng(9), AREA)
    b = upright(objs, np.random.default_rng(9), AREA)
    assert all(np.array_equal(p[0], q[0]) and np.array_equal(p[1], q[1]) for p, q in zip(a, b))
