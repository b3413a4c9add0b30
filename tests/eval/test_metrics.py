"""Pose metrics on analytic cases with known answers, and scoring a split end to end."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.eval import metrics as M
from sogt.eval.results import Estimate, read_results, write_results
from sogt.eval.score import greedy_match, score_results

K = np.array([[572.4, 0.0, 320.0], [0.0, 573.6, 240.0], [0.0, 0.0, 1.0]])


def cube_points(n=500, seed=0, side=100.0):
    return np.random.default_rng(seed).uniform(-side / 2, side / 2, (n, 3))


def test_pure_translation_error_of_k_mm_gives_add_k():
    pts = cube_points()
    R = Rotation.random(random_state=1).as_matrix()
    t = np.array([10.0, -20.0, 800.0])
    for k in (0.5, 3.0, 17.0):
        d = np.array([2.0, -6.0, 3.0]) / 7.0 * k
        assert np.isclose(M.add(R, t + d, R, t, pts), k)
        assert M.adi(R, t + d, R, t, pts) <= k + 1e-9
        assert np.isclose(M.translation_error_mm(t + d, t), k)
        assert M.rotation_error_deg(R, R) < 1e-6


def test_rotation_error_and_adi_of_a_symmetric_flip():
    R = np.eye(3)
    flip = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    assert np.isclose(M.rotation_error_deg(flip, R), 180.0)
    # A box symmetric under the flip: ADD-S is 0, ADD is not.
    pts = cube_points()
    pts = np.concatenate([pts, pts @ flip.T])
    t = np.array([0.0, 0.0, 700.0])
    assert M.adi(flip, t, R, t, pts) < 1e-9 and M.add(flip, t, R, t, pts) > 10


def test_mssd_with_a_discrete_symmetry():
    pts = cube_points() * np.array([1.0, 0.6, 0.3])
    flip = np.eye(4)
    flip[:3, :3] = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    info = {"symmetries_discrete": [flip.ravel().tolist()]}
    syms = M.symmetry_transformations(info)
    assert len(syms) == 2
    t = np.array([5.0, 5.0, 900.0])
    R_e = flip[:3, :3]
    assert M.mssd(R_e, t, np.eye(3), t, pts, syms) < 1e-9
    no_sym = M.symmetry_transformations({})
    expected = np.linalg.norm(pts @ R_e.T - pts, axis=1).max()
    assert np.isclose(M.mssd(R_e, t, np.eye(3), t, pts, no_sym), expected)
    # A translation on top adds exactly its length (every point moves by it).
    assert np.isclose(M.mssd(R_e, t + [0, 0, 4.0], np.eye(3), t, pts, syms), 4.0)


def test_mssd_with_a_continuous_symmetry_is_within_the_sampling_step():
    a = np.random.default_rng(2).uniform(0, 2 * np.pi, 400)
    pts = np.c_[30 * np.cos(a), 30 * np.sin(a), np.linspace(-40, 40, 400)]  # a cylinder about z
    syms = M.symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]})
    R_e = Rotation.from_euler("z", 37, degrees=True).as_matrix()
    t = np.array([0.0, 0.0, 800.0])
    err = M.mssd(R_e, t, np.eye(3), t, pts, syms)
    step = 2 * np.pi / np.ceil(np.pi / 0.01)
    assert err <= 30 * step  # at most one sampling step of arc at the radius
    assert M.mssd(R_e, t, np.eye(3), t, pts, M.symmetry_transformations({})) > 15


def test_mspd_is_in_pixels():
    xy = np.random.default_rng(3).uniform(-40, 40, (300, 2))
    pts = np.c_[xy, np.zeros(300)]  # a planar object facing the camera: every point at depth Z
    Z, dx = 1000.0, 5.0
    t = np.array([0.0, 0.0, Z])
    err = M.mspd(np.eye(3), t + [dx, 0, 0], np.eye(3), t, K, pts, [(np.eye(3), np.zeros(3))])
    assert np.isclose(err, K[0, 0] * dx / Z)


def plane_depth(z, box):
    d = np.zeros((48, 64))
    x0, y0, x1, y1 = box
    d[y0:y1, x0:x1] = z
    return d


def test_vsd_on_a_plane():
    Kc = np.array([[500.0, 0, 32.0], [0, 500.0, 24.0], [0, 0, 1.0]])
    gt = plane_depth(1000.0, (10, 10, 50, 40))
    # The estimate 12 mm behind the GT over the same pixels, diameter 100 mm: every
    # pixel's distance error is 0.12-0.121 diameters (the ray factor is at most 1.0008 here).
    est = plane_depth(1012.0, (10, 10, 50, 40))
    e = M.vsd(est, gt, gt.copy(), Kc, diameter=100.0)
    taus = M.BOP_FRACTIONS
    assert np.array_equal(e, np.where(taus <= 0.12, 1.0, 0.0))
    # Half-overlapping planes at the same depth: union 2 A - I, errors only off the overlap.
    shifted = plane_depth(1000.0, (30, 10, 70, 40))
    e2 = M.vsd(shifted, gt, gt.copy(), Kc, diameter=100.0)
    a_gt, a_est, inter = 40 * 30, 34 * 30, 20 * 30  # the estimate is clipped by the image
    assert np.allclose(e2, (a_gt + a_est - 2 * inter) / (a_gt + a_est - inter))
    assert np.array_equal(M.vsd(gt, gt, gt.copy(), Kc, 100.0), np.zeros(len(taus)))


@pytest.mark.parametrize("centres", ["opencv", "bop"])
def test_vsd_renders_follow_the_chosen_pixel_centres(centres):
    """A 100 mm square facing the camera at 1 m, and an estimate 0.3 px to the right. Pixel
    (u, v) is covered when (u + o, v + o) falls inside the projected square (o = 0 for
    OpenCV's centres, 0.5 for bop_toolkit's renderer): the columns covered, and so the VSD of
    the estimate (1 - IoU, the depths being equal), follow from the square's projected edges."""
    import math

    import trimesh

    from sogt.catalog.mesh import object_from_mesh
    from sogt.catalog.objectset import ObjectSet
    from sogt.eval.score import PIXEL_CENTRES, Scorer
    from sogt.catalog.presets import PRESETS

    LM_K = PRESETS['lm'].K_array

    square = trimesh.Trimesh([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]], [[0, 1, 2], [0, 2, 3]],
                             process=False)
    objset = ObjectSet("square", {1: object_from_mesh(square, 1)}, K=LM_K, width=640, height=480)
    scorer = Scorer(objset, pixel_centres=centres)
    t_gt = np.array([0.0, 0.0, 1000.0])
    shift_px = 0.3
    t_est = t_gt + [shift_px * 1000.0 / LM_K[0, 0], 0.0, 0.0]
    d_gt = scorer.depth(1, LM_K, np.eye(3), t_gt, 640, 480)
    d_est = scorer.depth(1, LM_K, np.eye(3), t_est, 640, 480)
    o = PIXEL_CENTRES[centres]

    def columns(x_mm):  # the integer u with lo <= u + o <= hi
        lo, hi = (LM_K[0, 2] + LM_K[0, 0] * (x_mm + s) / 1000.0 for s in (-50.0, 50.0))
        return set(range(math.ceil(lo - o), math.floor(hi - o) + 1))

    cols_gt, cols_est = columns(0.0), columns(t_est[0])
    assert set(np.flatnonzero(d_gt.any(axis=0))) == cols_gt
    assert set(np.flatnonzero(d_est.any(axis=0))) == cols_est
    iou = len(cols_gt & cols_est) / len(cols_gt | cols_est)
    # No test depth (0 counts as visible in BOP19): VSD is 1 - IoU at every tau.
    e = M.vsd(d_est, d_gt, np.zeros((480, 640), np.float32), LM_K, diameter=141.42)
    assert np.allclose(e, 1.0 - iou, atol=1e-12)
    # The two conventions disagree on this case: 1/58 under OpenCV's, 0 under bop_toolkit's.
    assert np.isclose(1.0 - iou, {"opencv": 1 / 58, "bop": 0.0}[centres])


def test_auc():
    assert np.isclose(M.auc([0.0] * 5), 1.0, atol=1e-3)
    assert np.isclose(M.auc([50.0] * 4), 0.5, atol=2e-3)
    assert M.auc([np.inf, np.inf]) == 0.0


def test_greedy_match_follows_score_order():
    err = np.array([[1.0, 0.5], [0.2, 3.0]])
    ok = err < 2.0
    # The first (best-scored) estimate takes GT 1 (its lower error); the second then GT 0.
    assert greedy_match(err, ok).tolist() == [True, True]
    assert greedy_match(err[:1], ok[:1]).tolist() == [False, True]


def test_scoring_gt_as_estimates_gives_full_recall(rendered, tmp_path):
    from sogt.bop.scenewise import SceneReader, list_scene_dirs

    ests = []
    for d in list_scene_dirs(rendered / "train_pbr"):
        scene = SceneReader(d)
        for im_id in scene.im_ids:
            for ins in scene.frame(im_id).instances:
                ests.append(Estimate(scene.scene_id, im_id, ins.obj_id, 1.0, ins.R, ins.t))
    write_results(tmp_path / "r.csv", ests)
    back = read_results(tmp_path / "r.csv")
    assert len(back) == len(ests) and np.allclose(back[3].R, ests[3].R, atol=1e-8)
    scores = score_results(back, rendered, "train_pbr")
    overall = scores["overall"]
    for key, value in overall.items():
        if key not in ("instances", "estimated", "median_re_deg", "median_te_mm"):
            assert value == pytest.approx(1.0, abs=2e-3), key
    assert overall["estimated"] == overall["instances"] and overall["median_re_deg"] < 1e-3
    assert overall["median_te_mm"] < 1e-3
    # Move every estimate by 6% of its object's diameter along x: ADD(-S) 0.05d fails, 0.1d holds.
    from sogt.catalog.objectset import load_models_dir

    objs = load_models_dir(rendered / "models")
    moved = [Estimate(e.scene_id, e.im_id, e.obj_id, e.score, e.R, e.t + [0.06 * objs[e.obj_id].diameter, 0, 0])
             for e in back]
    s2 = score_results(moved, rendered, "train_pbr", use_vsd=False)
    for obj_id, v in s2["per_object"].items():
        if any(k.startswith("symmetries") for k in objs[int(obj_id)].info):
            assert v["ADD(-S)_0.1d"] == 1.0  # ADD-S: the nearest point is nearer than the shift
        else:
            assert v["ADD(-S)_0.05d"] == 0.0 and v["ADD(-S)_0.1d"] == 1.0, obj_id
    assert np.isnan(s2["overall"]["AR_VSD"]) and 0.0 < s2["overall"]["AR_MSSD"] < 1.0
    shifts = [0.06 * objs[e.obj_id].diameter for e in moved]
    assert s2["overall"]["median_te_mm"] == pytest.approx(np.median(shifts), rel=1e-6)
    # Turn every estimate by 10 degrees about the camera's z axis: the median rotation error is 10.
    turn = Rotation.from_euler("z", 10, degrees=True).as_matrix()
    turned = [Estimate(e.scene_id, e.im_id, e.obj_id, e.score, turn @ e.R, e.t) for e in back]
    s3 = score_results(turned, rendered, "train_pbr", use_vsd=False)
    assert s3["overall"]["median_re_deg"] == pytest.approx(10.0, abs=1e-4)
    # Half of them without an estimate: more than half missing makes the median infinite.
    s4 = score_results(back[: len(back) // 3], rendered, "train_pbr", use_vsd=False)
    assert s4["overall"]["estimated"] < s4["overall"]["instances"] / 2 and s4["overall"]["median_re_deg"] == np.inf


def test_the_chance_rotation_error_is_the_median_angle_of_a_random_rotation():
    """The angle of a uniform random rotation has CDF (θ - sin θ)/π; 200,000 samples agree."""
    theta = np.radians(M.RANDOM_ROTATION_MEDIAN_DEG)
    assert (theta - np.sin(theta)) / np.pi == pytest.approx(0.5, abs=1e-5)
    angles = Rotation.random(200_000, random_state=0).magnitude()
    assert np.degrees(np.median(angles)) == pytest.approx(M.RANDOM_ROTATION_MEDIAN_DEG, abs=0.3)
