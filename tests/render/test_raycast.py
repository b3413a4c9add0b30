"""The GT ray-cast pass against analytic shapes and brute-force references."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from conftest import LM_K, TESTS, analytic_set
from reference import ray_box, ray_triangles
from sogt.camera import camera_center_in_model, pixel_rays, project, transform
from sogt.gt import first_hit, in_image, q0_channels, q0_from_p0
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
    assert np.array_equal(inside.u, whole.u) and np.array_equal(inside.p0, whole.p0)
    assert len(whole.margin_u) > 0 and whole.margin_u.min() < 0
    assert not in_image(whole.margin_u, whole.margin_v, W, H).any()
    canvas = zip(np.r_[whole.u, whole.margin_u] + W, np.r_[whole.v, whole.margin_v] + H)
    assert sorted(canvas) == sorted(zip(large.u, large.v))


def test_behind_camera_gives_no_hits(caster):
    hits = caster.cast_frame(LM_K, [(np.eye(3), np.array([0.0, 0.0, -500.0]))], [1], W, H)
    assert len(hits.u) == 0


def _box_hits_on_canvas(K, R, t, lo, hi, window):
    """Reference: every canvas pixel whose ray meets the box, by a vectorised slab test."""
    vv, uu = np.mgrid[window[1]:window[3], window[0]:window[2]]
    d = pixel_rays(K, uu.ravel(), vv.ravel()) @ R  # model-frame directions
    o = camera_center_in_model(R, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    enter = np.nanmax(np.minimum(t1, t2), axis=1)
    leave = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = leave >= np.maximum(enter, 0)
    return set(zip(uu.ravel()[hit].tolist(), vv.ravel()[hit].tolist()))


def test_object_straddling_the_camera_plane_casts_a_bounded_window(caster, analytic_objects):
    # The 60 x 120 x 40 box, turned to span z = -50 ... 70 mm beside the camera (outside its
    # bounding sphere): its near part fills a strip of the 3x canvas, and its part behind the
    # camera must not open the whole canvas.
    R, t = Rotation.from_euler("x", 90, degrees=True).as_matrix(), np.array([100.0, 0.0, 10.0])
    window = (-W, -H, 2 * W, 2 * H)
    box = caster.projected_windows(np.array([caster.slot(3)]), LM_K, R[None], t[None], window)[0]
    assert box is not None and (box[2] - box[0]) * (box[3] - box[1]) < 0.5 * (3 * W) * (3 * H)
    hits = caster.cast_frame(LM_K, [(R, t)], [3], W, H, margin=1)
    got = set(zip(np.r_[hits.u, hits.margin_u].tolist(), np.r_[hits.v, hits.margin_v].tolist()))
    ref = _box_hits_on_canvas(LM_K, R, t, analytic_objects[3].box_min, analytic_objects[3].box_max, window)
    assert len(ref) > 20000
    assert len(got ^ ref) <= 0.002 * len(ref)  # grazing rays along the box's edges only


def test_bounding_vertices_contain_the_hull(real_objects):
    from scipy.spatial import Delaunay

    from sogt.catalog.models_info import bounding_vertices

    for obj in real_objects.objects.values():
        hull = obj.hull_vertices
        bound = bounding_vertices(hull, most=16)
        assert len(bound) <= 48 < len(hull)
        # Every hull vertex lies inside (or on) the bounding polytope.
        inside = Delaunay(bound).find_simplex(hull, tol=1e-6) >= 0
        assert inside.all()
    small = real_objects[1].hull_vertices[:10]
    assert bounding_vertices(small) is small


def test_q0_of_the_cast_equals_q0_from_p0(caster, analytic_objects):
    poses = [(Rotation.random(random_state=k).as_matrix(), np.array([80.0 * k - 80, 10.0, 650.0])) for k in range(3)]
    obj_ids = [1, 2, 3]
    hits = caster.cast_frame(LM_K, poses, obj_ids, W, H, with_q0=True)
    for k, ((R, t), obj_id) in enumerate(zip(poses, obj_ids)):
        sl = hits.of(k)
        obj = analytic_objects[obj_id]
        q0, valid = q0_from_p0(hits.p0[sl], camera_center_in_model(R, t), obj.box_min, obj.box_max)
        assert sl.stop - sl.start > 1000 and valid.any()
        # The same lines of maths, fused into the device kernel: the same bits.
        assert np.array_equal(hits.q6[sl], q0_channels(q0))
        assert np.array_equal(hits.valid[sl], valid)


SCALAR_PROBE = """
import sys, numpy as np
sys.path.insert(0, {tests!r})
from conftest import LM_K, analytic_set
from scipy.spatial.transform import Rotation
from sogt.render.raycast import RayCaster
caster = RayCaster(analytic_set().objects, {variant!r})
# The third object straddles the image's right border, so that the margin has hits too.
poses = [(Rotation.random(random_state=k).as_matrix(), np.array([500.0 * k, 0.0, 1800.0])) for k in range(3)]
h = caster.cast_frame(LM_K, poses, [1, 2, 3], 640, 480, margin=1, with_q0=True)
np.savez({out!r}, inst=h.inst, u=h.u, v=h.v, p0=h.p0, z=h.z, q6=h.q6, valid=h.valid,
         margin_inst=h.margin_inst, margin_u=h.margin_u, margin_v=h.margin_v)
"""


def test_scalar_and_llvm_variants_give_the_same_hits(tmp_path):
    import subprocess
    import sys

    out = {}
    for variant in ("scalar_rgb", "llvm_ad_rgb"):
        path = tmp_path / f"{variant}.npz"
        code = SCALAR_PROBE.format(tests=str(TESTS), variant=variant, out=str(path))
        subprocess.run([sys.executable, "-c", code], check=True)
        out[variant] = np.load(path)
    scalar, llvm = out["scalar_rgb"], out["llvm_ad_rgb"]
    assert len(scalar["u"]) > 1000 and len(scalar["margin_u"]) > 200
    for name in scalar.files:
        assert np.array_equal(scalar[name], llvm[name]), name


def test_waves_of_rays_give_the_same_hits(caster, monkeypatch):
    import sogt.render.raycast as raycast

    # The third object straddles the image's right border: the margin's hits come in waves too.
    poses = [(Rotation.random(random_state=k).as_matrix(), np.array([x, 0.0, 500.0])) for k, x in enumerate((-90, 0, 270))]
    whole = caster.cast_frame(LM_K, poses, [1, 2, 3], W, H, margin=1, with_q0=True)
    monkeypatch.setattr(raycast, "WAVE_RAYS", 5000)  # a window's rows split across waves
    waves = caster.cast_frame(LM_K, poses, [1, 2, 3], W, H, margin=1, with_q0=True)
    assert len(whole.u) > 5 * 5000
    assert len(whole.margin_u) > 0
    for name in ("inst", "u", "v", "p0", "z", "offsets", "q6", "valid", "margin_inst", "margin_u", "margin_v",
                 "margin_offsets"):
        assert np.array_equal(getattr(whole, name), getattr(waves, name)), name
