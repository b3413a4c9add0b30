"""Frame-level masks and gt_info against per-instance references."""

import numpy as np

from sogt.gt import first_hit, gt_info, gt_infos, in_image, instance_masks

W, H = 64, 48


def random_hits(rng, n):
    """Hits of n instances over a 3x canvas, each pixel at most once per instance."""
    inst, u, v, z = [], [], [], []
    for k in range(n):
        x0, y0 = rng.integers(-W, 2 * W - 20), rng.integers(-H, 2 * H - 20)
        vv, uu = np.mgrid[y0:y0 + rng.integers(1, 30), x0:x0 + rng.integers(1, 30)]
        keep = rng.random(uu.size) < 0.8
        inst.append(np.full(keep.sum(), k))
        u.append(uu.ravel()[keep])
        v.append(vv.ravel()[keep])
        z.append(rng.uniform(500, 900, keep.sum()))
    return [np.concatenate(a) for a in (inst, u, v, z)]


def test_instance_masks_and_infos_equal_the_per_instance_loop():
    rng = np.random.default_rng(3)
    for trial in range(20):
        n = int(rng.integers(1, 7))
        inst, u, v, z = random_hits(rng, n)
        ids, _ = first_hit(inst, u, v, z, W, H)
        wanted = sorted(rng.choice(n, int(rng.integers(0, n + 1)), replace=False).tolist())
        full, visib, full_px, visib_px = instance_masks(inst, u, v, ids, wanted, W, H)
        depth_valid = rng.random((H, W)) < 0.9
        infos = gt_infos(full_px, visib_px, len(wanted), W, H, depth_valid)
        assert full.shape == visib.shape == (len(wanted), H, W)
        for row, k in enumerate(wanted):
            mine = inst == k
            inside = mine & in_image(u, v, W, H)
            ref_full = np.zeros((H, W), bool)
            ref_full[v[inside], u[inside]] = True
            ref_visib = ref_full & (ids == k)
            assert np.array_equal(full[row], ref_full)
            assert np.array_equal(visib[row], ref_visib)
            vv, uu = np.nonzero(ref_visib)
            assert infos[row] == gt_info(u[mine], v[mine], uu, vv, W, H, depth_valid)
        # The caster's split: hits in the image, and the margin's apart (FrameHits.margin).
        inside = in_image(u, v, W, H)
        split = instance_masks(inst[inside], u[inside], v[inside], ids, wanted, W, H,
                               (inst[~inside], u[~inside], v[~inside]))
        assert np.array_equal(split[0], full) and np.array_equal(split[1], visib)
        assert gt_infos(split[2], split[3], len(wanted), W, H, depth_valid) == infos


def test_gt_infos_boxes_and_counts_by_hand():
    # Instance 0: a 3-pixel row, one pixel left of the image; instance 1: nothing visible.
    full = (np.array([0, 0, 0, 1]), np.array([-1, 0, 1, 5]), np.array([2, 2, 2, 7]))
    visib = (np.array([0, 0]), np.array([0, 1]), np.array([2, 2]))
    a, b = gt_infos(full, visib, 2, W, H)
    assert a["bbox_obj"] == [-1, 2, 2, 0] and a["bbox_visib"] == [0, 2, 1, 0]
    assert (a["px_count_all"], a["px_count_valid"], a["px_count_visib"]) == (3, 2, 2)
    assert a["visib_fract"] == 2 / 3
    assert b["bbox_obj"] == b["bbox_visib"] == [-1, -1, -1, -1] and b["px_count_all"] == 1


def test_gt_infos_merges_an_instances_runs():
    # Instance 0's pixels in two runs (the image's, then the margin's), as instance_masks gives.
    full = (np.array([0, 0, 1, 0]), np.array([3, 4, 5, -2]), np.array([2, 6, 7, 1]))
    visib = (np.array([0]), np.array([3]), np.array([2]))
    a, b = gt_infos(full, visib, 2, W, H)
    assert a["bbox_obj"] == [-2, 1, 6, 5] and a["px_count_all"] == 3
    assert b["px_count_all"] == 1 and b["bbox_obj"] == [-1, -1, -1, -1]


def test_first_hit_with_every_hit_outside_the_image():
    ids, zmap = first_hit(np.array([0, 1]), np.array([-3, W + 2]), np.array([4, 5]), np.array([600.0, 700.0]), W, H)
    assert (ids == -1).all() and (zmap == 0).all()
