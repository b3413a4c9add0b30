"""The GT of one frame from its ray cast (sogt.gt.frame): the dense windows against the
per-pixel functions over the same hits, and analytic cubes facing the camera: their boxes,
depths and visibility, with a background, with visible masks from elsewhere, off the image."""

import math

import numpy as np
import pytest

from sogt.gt.frame import FrameGT, frame_gt
from sogt.gt.targets import instance_targets

W, H = 64, 48
K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]])
# Cube 1 (100 mm) facing the camera: in front at 600 mm, at 900 mm mostly behind that one, and
# behind the camera.
POSES = [(np.eye(3), np.array([0.0, 0.0, 600.0])), (np.eye(3), np.array([60.0, 5.0, 900.0])),
         (np.eye(3), np.array([0.0, 0.0, -600.0]))]


@pytest.fixture(scope="module")
def hits(analytic_objects):
    from sogt.render.raycast import RayCaster

    return RayCaster(analytic_objects.objects).cast_frame(K, POSES, [1, 1, 1], W, H, margin=1, with_q0=True)


def square_box(t, half=50.0):
    """Inclusive [x1, y1, x2, y2] of the pixels whose centres (integers) see the cube's front
    face, the square of side 2 half at depth t_z - half."""
    z = t[2] - half
    lo = [K[a, 2] + K[a, a] * (t[a] - half) / z for a in (0, 1)]
    hi = [K[a, 2] + K[a, a] * (t[a] + half) / z for a in (0, 1)]
    return [math.ceil(lo[0]), math.ceil(lo[1]), math.floor(hi[0]), math.floor(hi[1])]


def square_mask(box):
    x1, y1, x2, y2 = box
    mask = np.zeros((H, W), bool)
    mask[y1:y2 + 1, x1:x2 + 1] = True
    return mask


def test_cubes_facing_the_camera_give_their_boxes_depths_and_occlusion(hits):
    # The room behind at 500 mm over the left half: nearer than the cubes there.
    background = np.full((H, W), 1e4)
    background[:, :W // 2] = 500.0
    gt = frame_gt(hits, [0, 1, 2], [0, 1, 2], [1, 1, 1], W, H, background=background)
    front, back = square_box(POSES[0][1]), square_box(POSES[1][1])
    assert gt.targets[0].xyxy == front and gt.targets[1].xyxy == back and gt.targets[2] is None
    right = np.arange(W) >= W // 2
    seen = [square_mask(front) & right, square_mask(back) & ~square_mask(front) & right]
    assert seen[0].any() and seen[1].any()
    np.testing.assert_array_equal(gt.ids, np.select(seen, [0, 1], -1))
    np.testing.assert_array_equal(gt.zmap, np.select(seen, [550.0, 850.0], background))
    for k in (0, 1):
        np.testing.assert_array_equal(gt.masks_visib[k], seen[k])
        np.testing.assert_array_equal(gt.masks_full[k], square_mask((front, back)[k]))
    assert not gt.masks_full[2].any() and not gt.masks_visib[2].any()  # behind the camera
    for info, box, visible in zip(gt.infos, (front, back), seen):
        n = square_mask(box).sum()
        assert (info["px_count_all"], info["px_count_visib"], info["visib_fract"]) == (n, visible.sum(),
                                                                                       visible.sum() / n)
        # BOP's boxes: (x, y, max - min, max - min), of the pixels' integer coordinates.
        assert info["bbox_obj"] == [box[0], box[1], box[2] - box[0], box[3] - box[1]]
        vv, uu = np.nonzero(visible)
        assert info["bbox_visib"] == [uu.min(), vv.min(), uu.max() - uu.min(), vv.max() - vv.min()]
    assert gt.infos[2]["px_count_all"] == 0 and gt.infos[2]["bbox_obj"] == [-1, -1, -1, -1]
    # P0 over the front face: model points at z = -50 (the face towards the camera).
    np.testing.assert_allclose(gt.targets[0].p0[..., 2], -50.0, atol=1e-3)
    assert gt.depth is None and gt.poses is None  # set by a renderer that knows them


def test_without_a_background_the_depth_is_0_off_the_objects(hits):
    gt = frame_gt(hits, [0, 1], [0, 1], [1, 1], W, H)
    np.testing.assert_array_equal(gt.zmap[gt.ids < 0], 0.0)
    assert set(np.unique(gt.zmap)) == {0.0, 550.0, 850.0}
    # The back cube shows only where the front one does not cover it.
    np.testing.assert_array_equal(gt.masks_visib[1], gt.ids == 1)
    np.testing.assert_array_equal(gt.masks_visib[1], gt.masks_full[1] & ~gt.masks_full[0])


def test_only_the_slots_asked_for_get_gt_but_all_occlude(hits):
    gt = frame_gt(hits, [1], [4], [1], W, H)
    assert len(gt.targets) == len(gt.masks_visib) == len(gt.infos) == 1
    assert gt.targets[0].gt_id == 4 and gt.infos[0]["visib_fract"] < 1.0  # slot 0 still hides it


def test_visible_masks_from_elsewhere_decide_visibility(hits):
    everywhere, nowhere = np.ones((H, W), bool), np.zeros((H, W), bool)
    gt = frame_gt(hits, [0, 1, 2], [7, 3, 9], [1, 1, 1], W, H, visible={7: nowhere, 3: everywhere, 9: everywhere})
    assert gt.infos is None and gt.ids is None and gt.zmap is None
    assert [t.gt_id for t in gt.targets[:2]] == [7, 3] and gt.targets[2] is None
    assert gt.masks_visib[0] is nowhere and gt.masks_visib[1] is everywhere
    # The back cube counts as seen wherever it is cast, hidden or not; the front one nowhere.
    assert not gt.targets[0].mask_visib.any()
    np.testing.assert_array_equal(gt.targets[1].mask_visib, gt.targets[1].mask_full)
    assert gt.targets[1].mask_full.all() and gt.targets[1].xyxy == square_box(POSES[1][1])


def test_visible_masks_from_elsewhere_leave_the_full_masks_to_the_targets(hits):
    """No (H, W) full mask is made that nobody reads; each target's crop equals the cast's."""
    given = frame_gt(hits, [0, 1, 2], [0, 1, 2], [1, 1, 1], W, H, visible={g: np.ones((H, W), bool) for g in range(3)})
    cast = frame_gt(hits, [0, 1, 2], [0, 1, 2], [1, 1, 1], W, H)
    assert given.masks_full is None and given.infos is None
    for a, b in zip(given.targets, cast.targets):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a.mask_full, b.mask_full)


def test_a_frame_record_holds_what_it_is_given():
    gt = FrameGT([1], [np.zeros((2, 2), bool)], [np.zeros((2, 2), bool)], None, [None])
    assert (gt.ids, gt.zmap, gt.depth, gt.poses) == (None, None, None, None) and gt.obj_ids == [1]


def _frame_from_hit_lists(hits, slots, width, height):
    """The frame's GT the slow way: from the compacted hit lists, with the per-pixel
    functions (`first_hit`, `instance_masks`, `gt_infos`, `instance_targets`)."""
    from sogt.gt import first_hit, gt_infos, instance_masks

    ids, zmap = first_hit(hits.inst, hits.u, hits.v, hits.z, width, height)
    full, visib, full_px, visib_px = instance_masks(hits.inst, hits.u, hits.v, ids, slots, width, height, hits.margin)
    infos = gt_infos(full_px, visib_px, len(slots), width, height)
    targets = [instance_targets(k, 1, hits.u[hits.of(s)], hits.v[hits.of(s)], hits.p0[hits.of(s)], hits.q6[hits.of(s)],
                                hits.valid[hits.of(s)], visib[k]) for k, s in enumerate(slots)]
    return ids, zmap, full, visib, infos, targets


def test_the_dense_windows_give_the_frame_of_the_hit_lists(analytic_objects):
    """`frame_gt` reads the caster's dense windows; the per-pixel functions over the same
    hits, compacted, give the same bits: ids, depth, masks, gt_info and every target."""
    from scipy.spatial.transform import Rotation

    from conftest import LM_K
    from sogt.gt.frame import frame_gt
    from sogt.render.raycast import RayCaster

    caster = RayCaster(analytic_objects.objects)
    rng = np.random.default_rng(5)
    cut = 0
    for trial in range(6):
        n = int(rng.integers(3, 9))
        poses = [(Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix(),
                  np.array([rng.uniform(-300, 300), rng.uniform(-250, 250), rng.uniform(250, 900)])) for _ in range(n)]
        obj_ids = [int(rng.integers(1, 4)) for _ in range(n)]
        hits = caster.cast_frame(LM_K, poses, obj_ids, 640, 480, margin=1, with_q0=True)
        assert any(b is not None and (b[0] == 0 or b[2] == 640 or b[1] == 0 or b[3] == 480) for b in hits.windows) \
            or trial  # the first frame is cut by the image border
        slots = [s for s in range(n) if s % 3 != 1]  # some instances occlude without GT
        gt = frame_gt(hits, slots, list(range(len(slots))), [1] * len(slots), 640, 480)
        ids, zmap, full, visib, infos, targets = _frame_from_hit_lists(hits, slots, 640, 480)
        assert np.array_equal(gt.ids, ids) and np.array_equal(gt.zmap, zmap)
        assert np.array_equal(np.array(gt.masks_full), full) and np.array_equal(np.array(gt.masks_visib), visib)
        assert gt.infos == infos
        cut += sum(i["px_count_all"] > i["px_count_valid"] > 0 for i in infos)
        for mine, ref in zip(gt.targets, targets):
            assert (mine is None) == (ref is None)
            if ref is not None:
                assert mine.xyxy == ref.xyxy
                for name in ("p0", "q6", "valid", "mask_full", "mask_visib"):
                    a, b = getattr(mine, name), getattr(ref, name)
                    assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert cut >= 3  # instances cut by the border: their silhouette's margin counts too
