"""Scoring pose estimates against a split (sogt.eval.score): bop_toolkit's matching and
recalls, written out slowly below, on a tiny analytic dataset; the VSD depth renders' pixel
centres; the rasterizer's subpixel snap; and the refusals of a split that cannot be scored."""

import json
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import LM_K, box_object, cube_object
from sogt.catalog.objectset import ObjectSet, load_models_dir
from sogt.errors import SogtError, SogtWarning
from sogt.eval import metrics as M
from sogt.eval.results import Estimate, read_results, write_results
from sogt.eval.score import (KEYS, Scorer, criteria, format_table, greedy_match, json_scores, matched_errors,
                             matched_estimates, score_results, snapped_model)
from sogt.testing import make_bop_dataset

W, H = 160, 120
K_SMALL = LM_K * np.array([[0.25], [0.25], [1.0]])


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A 160 x 120 split of 4 images with 3-6 cubes and boxes each (some of the same object,
    one instance below visib_fract 0.1 beside better-seen ones)."""
    objset = ObjectSet("tiny", {1: cube_object(1), 3: box_object(3, (60.0, 120.0, 40.0))}, K=K_SMALL,
                       width=W, height=H)
    return make_bop_dataset(tmp_path_factory.mktemp("tiny"), objset, n_images=4, per_image=(3, 6), seed=4,
                            z_range=(400.0, 800.0))


def gt_instances(root):
    """[(scene_id, im_id, obj_id, R, t, visib_fract)] read straight from the JSON files."""
    out = []
    for scene in sorted((root / "train_pbr").iterdir()):
        gt = json.loads((scene / "scene_gt.json").read_text())
        info = json.loads((scene / "scene_gt_info.json").read_text())
        for im in sorted(gt, key=int):
            for g, i in zip(gt[im], info[im]):
                out.append((int(scene.name), int(im), g["obj_id"], np.array(g["cam_R_m2c"], float).reshape(3, 3),
                            np.array(g["cam_t_m2c"], float), i["visib_fract"]))
    return out


def perturbed(gts, seed):
    """One estimate per GT instance, off by up to 8 degrees and 60 mm, and a wrong one for
    some, with random scores: recalls strictly between 0 and 1, and matches that depend on
    the score order."""
    rng = np.random.default_rng(seed)
    ests = []
    for scene_id, im_id, obj_id, R, t, _ in gts:
        turn = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.radians(rng.uniform(0, 8))).as_matrix()
        ests.append(Estimate(scene_id, im_id, obj_id, float(rng.random()), turn @ R, t + rng.normal(size=3) * 20))
        if rng.random() < 0.4:
            ests.append(Estimate(scene_id, im_id, obj_id, float(rng.random()), R, t + [0.0, 0.0, 150.0]))
    return ests


def bop_reference(ests, gts, models, width):
    """bop_toolkit's eval_calc_errors and eval_calc_scores for objects without symmetries,
    pixel by pixel and point by point: per image and object, the top n estimates by score
    (n: the GT instances visible by >= 10%); each in turn takes the unmatched GT instance with
    the lowest error among those it gets right; recall = matched / instances. ADD(-S) and
    n°n cm (the paper's) are matched alike, n°n cm by max(re / n°, te / n cm)."""
    thresholds = {f"ADD(-S)_{k}d": k for k in (0.02, 0.05, 0.1)}
    matched, total = {}, 0
    groups = {}
    for g in gts:
        if g[5] >= 0.1:
            groups.setdefault(g[:3], []).append(g)
    for key, group in groups.items():
        total += len(group)
        mine = sorted((e for e in ests if (e.scene_id, e.im_id, e.obj_id) == key), key=lambda e: e.score,
                      reverse=True)[:len(group)]
        pts, diameter = models[key[2]].vertices, models[key[2]].diameter
        err = {name: np.zeros((len(mine), len(group))) for name in ("add", "mssd", "mspd", "re", "te")}
        for i, e in enumerate(mine):
            for j, g in enumerate(group):
                dist = [np.linalg.norm(e.R @ x + e.t - (g[3] @ x + g[4])) for x in pts]
                proj = [np.linalg.norm(uv(e.R @ x + e.t) - uv(g[3] @ x + g[4])) for x in pts]
                cos = np.clip((np.trace(e.R @ g[3].T) - 1) / 2, -1, 1)
                err["add"][i, j], err["mssd"][i, j], err["mspd"][i, j] = np.mean(dist), max(dist), max(proj)
                err["re"][i, j], err["te"][i, j] = np.degrees(np.arccos(cos)), np.linalg.norm(e.t - g[4])
        tests = {name: (err["add"], err["add"] < k * diameter) for name, k in thresholds.items()}
        for n in (2, 5):
            tests[f"{n}deg{n}cm"] = (np.maximum(err["re"] / n, err["te"] / (10 * n)),
                                     (err["re"] < n) & (err["te"] < 10 * n))
        for k in range(1, 11):
            tests[f"mssd{k}"] = err["mssd"], err["mssd"] < 0.05 * k * diameter
            tests[f"mspd{k}"] = err["mspd"], err["mspd"] < 5 * k * width / 640
        for name, (e, ok) in tests.items():
            taken = set()
            for i in range(len(mine)):
                best = None
                for j in range(len(group)):
                    if ok[i, j] and j not in taken and (best is None or e[i, j] < e[i, best]):
                        best = j
                if best is not None:
                    taken.add(best)
            matched[name] = matched.get(name, 0) + len(taken)
    out = {name: matched[name] / total for name in list(thresholds) + ["2deg2cm", "5deg5cm"]}
    out["AR_MSSD"] = np.mean([matched[f"mssd{k}"] / total for k in range(1, 11)])
    out["AR_MSPD"] = np.mean([matched[f"mspd{k}"] / total for k in range(1, 11)])
    return out, total


def uv(p):
    q = K_SMALL @ p
    return q[:2] / q[2]


def test_recalls_equal_bop_toolkit_s_definitions(tiny):
    gts = gt_instances(tiny)
    models = load_models_dir(tiny / "models")
    assert not any(M.is_symmetric(models[o].info) for o in models.obj_ids)
    for seed in (0, 1):
        ests = perturbed(gts, seed)
        want, total = bop_reference(ests, gts, models, W)
        got = score_results(ests, tiny, "train_pbr", use_vsd=False)["overall"]
        assert got["instances"] == total == sum(g[5] >= 0.1 for g in gts) < len(gts)
        for key, value in want.items():
            assert got[key] == pytest.approx(value, abs=1e-12), key
        assert 0 < want["AR_MSSD"] < 1 and 0 < want["AR_MSPD"] < 1 and 0 < want["5deg5cm"] < 1
        assert np.isnan(got["AR"]) and np.isnan(got["AR_VSD"])  # BOP's AR needs all three


def test_perfect_estimates_score_1_and_shifted_ones_less(tiny):
    gts, models = gt_instances(tiny), load_models_dir(tiny / "models")
    exact = [Estimate(s, i, o, 1.0, R, t) for s, i, o, R, t, visib in gts if visib >= 0.1]
    scores = score_results(exact, tiny, "train_pbr")  # with VSD: depth renders of the exact poses
    for key in KEYS:
        assert scores["overall"][key] == pytest.approx(1.0, abs=1e-3), key
    assert set(scores["per_object"]) == {"1", "3"}
    # The faint instance's exact pose too, at the same score: as in bop_toolkit, it takes one
    # of its image's n slots (n counts the instances seen by 10%), so a seen one goes unmatched.
    every = [Estimate(s, i, o, 1.0, R, t) for s, i, o, R, t, _ in gts]
    recall = score_results(every, tiny, "train_pbr", use_vsd=False)["overall"]["ADD(-S)_0.02d"]
    assert recall == bop_reference(every, gts, models, W)[0]["ADD(-S)_0.02d"] < 1
    # Every estimate 0.32 diameters off along x: every vertex is 0.32 d away, so MSSD is right
    # at the 4 thresholds of 0.35 d and over, and ADD(-S) at none.
    shifted = [Estimate(e.scene_id, e.im_id, e.obj_id, 1.0, e.R, e.t + [0.32 * models[e.obj_id].diameter, 0, 0])
               for e in exact]
    overall = score_results(shifted, tiny, "train_pbr", use_vsd=False)["overall"]
    assert overall["AR_MSSD"] == pytest.approx(0.4, abs=1e-12)
    assert overall["ADD(-S)_0.1d"] == 0.0 and overall["AR_MSPD"] < 1.0
    assert overall["median_te_mm"] == pytest.approx(np.median(
        [0.32 * models[g[2]].diameter for g in gts if g[5] >= 0.1]), rel=1e-9)


def test_options_select_instances_objects_and_scenes(tiny):
    gts = gt_instances(tiny)
    exact = [Estimate(s, i, o, 1.0, R, t) for s, i, o, R, t, _ in gts]
    every = score_results(exact, tiny, "train_pbr", use_vsd=False, visib_min=0.0)["overall"]
    assert every["instances"] == len(gts)
    cubes = score_results(exact, tiny, "train_pbr", use_vsd=False, obj_ids=[1])
    assert list(cubes["per_object"]) == ["1"]
    assert cubes["overall"]["instances"] == sum(g[2] == 1 and g[5] >= 0.1 for g in gts)
    with pytest.raises(SogtError, match=r"no GT instance with visib_fract >= 1.5 in /"):
        score_results(exact, tiny, "train_pbr", visib_min=1.5)
    with pytest.raises(SogtError, match=r"no GT instance of obj_id 9 with visib_fract >= 0.1 in scenes 0 of /"):
        score_results(exact, tiny, "train_pbr", obj_ids=[9], scenes=[0])
    with pytest.raises(SogtError, match=r"--scenes 7: no scene 000007 in .* \(found: 0\)"):
        score_results(exact, tiny, "train_pbr", scenes=[7])


def test_estimates_of_objects_not_in_their_image_warn(tiny):
    gts = gt_instances(tiny)
    ests = [Estimate(s, i, o, 1.0, R, t) for s, i, o, R, t, _ in gts]
    ests.append(Estimate(0, 0, 2, 1.0, np.eye(3), np.array([0.0, 0.0, 500.0])))  # no obj 2 anywhere
    with pytest.warns(SogtWarning, match=r"1 of \d+ estimates name an object that is not in their image.*obj_id 2"):
        score_results(ests, tiny, "train_pbr", use_vsd=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SogtWarning)  # the right ones alone: no warning
        score_results(ests[:-1], tiny, "train_pbr", use_vsd=False)


def test_a_scene_without_gt_info_is_refused(tmp_path):
    objset = ObjectSet("one", {1: cube_object(1)}, K=K_SMALL, width=W, height=H)
    root = make_bop_dataset(tmp_path, objset, n_images=1, per_image=1)
    (root / "train_pbr" / "000000" / "scene_gt_info.json").unlink()
    with pytest.raises(SogtError, match="000000 has no scene_gt_info.json"):
        score_results([], root, "train_pbr")


def test_unknown_pixel_centres_are_refused(analytic_objects):
    with pytest.raises(SogtError, match=r"unknown pixel centres 'middle' \(choose from bop, opencv\)"):
        Scorer(analytic_objects, use_vsd=False, pixel_centres="middle")


def test_matched_estimates_and_errors_by_hand():
    # Estimates in score order: the first takes GT 1 (its least error), the second GT 0 (its
    # least among those left); GT 2 gets none. Correctness plays no part.
    err = np.array([[5.0, 1.0, 9.0], [0.5, 0.1, 7.0]])
    assert matched_estimates(err).tolist() == [1, 0, -1]
    np.testing.assert_array_equal(matched_errors(err), [0.5, 1.0, np.inf])
    np.testing.assert_array_equal(matched_errors(err[:1]), [np.inf, 1.0, np.inf])
    # A given match (another error's) picks these errors at its pairs.
    np.testing.assert_array_equal(matched_errors(err, np.array([-1, 1, 0])), [np.inf, 0.1, 9.0])
    assert matched_estimates(np.zeros((0, 2))).tolist() == [-1, -1]


def test_criteria_cover_every_threshold_once():
    shape = (2, 3)
    err = {k: np.zeros(shape) for k in ("add", "adi", "re", "te", "mssd", "mspd")}
    err["vsd"] = np.zeros(shape + (10,))
    names = [name for name, _, _ in criteria(err, 100.0, False)]
    assert len(names) == len(set(names)) == 3 + 2 + 10 + 10 + 100
    # ADD(-S) is ADD-S only for objects with symmetries.
    err["adi"] = np.full(shape, 3.0)
    err["add"] = np.full(shape, 4.0)
    first = {s: next(criteria(err, 200.0, s)) for s in (False, True)}  # ADD(-S)_0.02d: below 4 mm
    assert first[False][1][0, 0] == 4.0 and first[True][1][0, 0] == 3.0
    assert not first[False][2].any() and first[True][2].all()


def test_snapped_vertices_project_onto_the_subpixel_grid_at_their_depth(analytic_objects):
    sphere = analytic_objects[2]
    R = Rotation.random(random_state=3).as_matrix()

    def pixels(cam):
        return (cam @ LM_K.T)[:, :2] / cam[:, 2:]

    for t, bits in ((np.array([20.0, -10.0, 600.0]), 8), (np.array([5.0, 0.0, 600.0]), 0),
                    (np.array([0.0, 0.0, 20.0]), 8)):  # the last: the sphere across the camera plane
        cam = sphere.vertices @ R.T + t
        snapped = snapped_model(sphere, LM_K, R, t, bits).vertices @ R.T + t
        ahead = cam[:, 2] > 0
        assert ahead.any() and (t[2] < 50) != ahead.all()
        grid = 2.0 ** bits
        near = cam[:, 2] > 1.0  # nearer the camera plane, pixels of 1e8 keep no digits for it
        uv0, uv1 = pixels(cam[near]), pixels(snapped[near])
        np.testing.assert_allclose(uv1 * grid, np.round(uv0 * grid), rtol=0, atol=1e-6)
        assert np.abs(uv1 - uv0).max() <= 0.5 / grid + 1e-9
        np.testing.assert_allclose(snapped[:, 2], cam[:, 2], rtol=1e-12)
        np.testing.assert_allclose(snapped[~ahead], cam[~ahead], rtol=1e-12)  # behind: unmoved


def test_json_scores_turn_non_finite_numbers_into_null():
    scores = {"overall": {"AR": 0.5, "AR_VSD": float("nan"), "median_re_deg": float("inf"), "instances": 3},
              "per_object": {"1": {"AR": float("nan")}}}
    out = json_scores(scores)
    assert out == {"overall": {"AR": 0.5, "AR_VSD": None, "median_re_deg": None, "instances": 3},
                   "per_object": {"1": {"AR": None}}}
    json.dumps(out, allow_nan=False)


def test_format_table_gives_percent_and_dashes():
    row = {**{k: 0.5 for k in KEYS}, "AR_VSD": float("nan"), "instances": 4, "estimated": 3,
           "median_re_deg": 1.3, "median_te_mm": float("inf")}
    lines = format_table({"per_object": {"7": {**row, "ADD(-S)_0.02d": 0.125}}, "overall": row}).splitlines()
    cells = {line.split()[0]: line.split() for line in lines[2:4]}
    assert cells["7"][:4] == ["7", "4", "3", "12.5"] and cells["all"][3] == "50.0"
    assert cells["all"][3 + KEYS.index("AR_VSD")] == "-"  # VSD skipped
    assert cells["all"][-2:] == ["1.3", "inf"]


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
