"""The GT ray-cast pass against analytic shapes and brute-force references."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from conftest import LM_K, analytic_set
from reference import ray_box, ray_triangles
from sogt.camera import camera_center_in_model, pixel_rays, project, transform
from sogt.gt import first_hit
from sogt.render.raycast import RayCaster

W, H = 640, 480


@pytest.fixture(scope="module")
def caster(analytic_objects):
    return RayCaster(analytic_objects.objects)


def test_cube_at_known_pose_matches_slab_reference(caster, analytic_objects):
    R = Rotation.from_euler("xyz", [30, 40, 10], degrees=True).as_matrix()
    t = np.array([20.0, -10.0, 700.0])
    hits = caster.cast_frame(LM_K, [(R, t)], [1], W, H)
    cube = analytic_objects[1]
    o0 = camera_center_in_model(R, t)
    got = {(u, v): p for u, v, p in zip(hits.u, hits.v, hits.p0)}
    # Every pixel of the hit window and a border of rays that must miss.
    uu, vv = np.meshgrid(np.arange(hits.u.min() - 4, hits.u.max() + 5), np.arange(hits.v.min() - 4, hits.v.max() + 5))
    d0 = pixel_rays(LM_K, uu.ravel(), vv.ravel()) @ R
    d0 /= np.linalg.norm(d0, axis=1, keepdims=True)
    ref_hits, mismatch = 0, 0
    for (u, v), d in zip(zip(uu.ravel(), vv.ravel()), d0):
        s = ray_box(o0, d, cube.box_min, cube.box_max)
        if s is None:
            mismatch += (u, v) in got
            continue
        ref_hits += 1
        if (u, v) not in got:
            mismatch += 1
            continue
        assert np.linalg.norm(got[(u, v)] - (o0 + s * d)) < 1e-4 * cube.diameter
    assert ref_hits > 10000
    # Only pixels whose ray grazes an edge may differ.
    assert mismatch <= 0.002 * ref_hits


def test_sphere_mesh_matches_brute_force_triangles(caster, analytic_objects):
    R = Rotation.random(random_state=3).as_matrix()
    t = np.array([-30.0, 25.0, 600.0])
    hits = caster.cast_frame(LM_K, [(R, t)], [2], W, H)
    sphere = analytic_objects[2]
    tri = sphere.vertices[sphere.faces]
    o0 = camera_center_in_model(R, t)
    rng = np.random.default_rng(0)
    for k in rng.choice(len(hits.u), 200, replace=False):
        d = pixel_rays(LM_K, hits.u[k:k + 1], hits.v[k:k + 1])[0] @ R
        d /= np.linalg.norm(d)
        ref = ray_triangles(o0, d, tri)
        assert ref is not None
        assert np.linalg.norm(hits.p0[k] - ref[1]) < 1e-4 * sphere.diameter
        # Depth is the camera-frame Z of P.
        assert abs(hits.z[k] - transform(R, t, ref[1][None])[0, 2]) < 1e-4 * sphere.diameter


def test_first_hit_equals_nearest_over_all_instances():
    objset = analytic_set()
    caster = RayCaster(objset.objects)
    poses = [
        (Rotation.from_euler("y", 20, degrees=True).as_matrix(), np.array([0.0, 0.0, 800.0])),
        (np.eye(3), np.array([40.0, 20.0, 650.0])),
        (Rotation.from_euler("x", 60, degrees=True).as_matrix(), np.array([-50.0, 10.0, 700.0])),
    ]
    obj_ids = [1, 3, 1]
    hits = caster.cast_frame(LM_K, poses, obj_ids, W, H)
    ids, zmap = first_hit(hits.inst, hits.u, hits.v, hits.z, W, H)
    assert set(np.unique(ids)) == {-1, 0, 1, 2}
    rng = np.random.default_rng(1)
    vv, uu = np.nonzero(np.ones((H, W)))
    pick = rng.choice(len(uu), 3000, replace=False)
    disagree = 0
    for u, v in zip(uu[pick], vv[pick]):
        best, best_z = -1, np.inf
        ray = pixel_rays(LM_K, [u], [v])[0]
        for k, ((R, t), o) in enumerate(zip(poses, obj_ids)):
            obj = objset[o]
            d = ray @ R
            s = ray_box(camera_center_in_model(R, t), d / np.linalg.norm(d), obj.box_min, obj.box_max)
            if s is not None:
                z = transform(R, t, (camera_center_in_model(R, t) + s * d / np.linalg.norm(d))[None])[0, 2]
                if z < best_z:
                    best, best_z = k, z
        disagree += ids[v, u] != best
        if ids[v, u] == best and best >= 0:
            assert abs(zmap[v, u] - best_z) < 1e-3
    assert disagree <= 3  # edge pixels only


def test_real_meshes_hit_the_surface(real_objects):
    caster = RayCaster(real_objects.objects)
    rng = np.random.default_rng(5)
    for obj_id, obj in real_objects.objects.items():
        R = Rotation.random(random_state=obj_id).as_matrix()
        t = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), 3 * obj.diameter + 300])
        hits = caster.cast_frame(LM_K, [(R, t)], [obj_id], W, H)
        assert len(hits.u) > 500
        mesh = trimesh.Trimesh(obj.vertices, obj.faces, process=False)
        sample = rng.choice(len(hits.u), min(3000, len(hits.u)), replace=False)
        _, dist, _ = trimesh.proximity.closest_point(mesh, hits.p0[sample])
        assert dist.max() < 1e-4 * obj.diameter
        # Each hit projects back onto its own pixel centre.
        uv = project(LM_K, transform(R, t, hits.p0[sample]))
        assert np.abs(uv - np.c_[hits.u[sample], hits.v[sample]]).max() < 1e-2


def test_canvas_margin_counts_pixels_outside_the_image(caster):
    # A cube straddling the left border: the 3x canvas sees all of it.
    t = np.array([-400.0, 0.0, 700.0])
    inside = caster.cast_frame(LM_K, [(np.eye(3), t)], [1], W, H, margin=0)
    whole = caster.cast_frame(LM_K, [(np.eye(3), t)], [1], W, H, margin=1)
    # bop_toolkit's way: a 3x larger image with the principal point shifted by (W, H).
    K3 = LM_K.copy()
    K3[0, 2] += W
    K3[1, 2] += H
    large = caster.cast_frame(K3, [(np.eye(3), t)], [1], 3 * W, 3 * H, margin=0)
    assert len(inside.u) < len(whole.u)
    assert inside.u.min() >= 0 and whole.u.min() < 0
    assert sorted(zip(whole.u + W, whole.v + H)) == sorted(zip(large.u, large.v))


def test_behind_camera_gives_no_hits(caster):
    hits = caster.cast_frame(LM_K, [(np.eye(3), np.array([0.0, 0.0, -500.0]))], [1], W, H)
    assert len(hits.u) == 0
