"""Per-instance target crops against a pixel-by-pixel reference."""

import numpy as np

from sogt.gt.targets import instance_targets

W, H = 64, 48


def test_instance_targets_equal_a_pixel_loop():
    rng = np.random.default_rng(11)
    for trial in range(10):
        # An instance's hits, some beyond the image's borders, each pixel once.
        x0, y0 = rng.integers(-10, W - 5), rng.integers(-10, H - 5)
        vv, uu = np.mgrid[y0:y0 + rng.integers(2, 30), x0:x0 + rng.integers(2, 30)]
        keep = rng.random(uu.size) < 0.7
        u, v = uu.ravel()[keep], vv.ravel()[keep]
        p0, q6 = rng.normal(size=(len(u), 3)), rng.normal(size=(len(u), 6))
        valid = rng.random((len(u), 3)) < 0.5
        visible = rng.random((H, W)) < 0.6
        tg = instance_targets(3, 7, u, v, p0, q6, valid, visible)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        if not inside.any():
            assert tg is None
            continue
        x1, y1, x2, y2 = u[inside].min(), v[inside].min(), u[inside].max(), v[inside].max()
        assert tg.xyxy == [x1, y1, x2, y2] and (tg.gt_id, tg.obj_id) == (3, 7)
        assert tg.p0.shape == (y2 - y1 + 1, x2 - x1 + 1, 3)
        ref = {"p0": np.zeros(tg.p0.shape), "q6": np.zeros(tg.q6.shape), "valid": np.zeros(tg.valid.shape, bool)}
        full = np.zeros(tg.p0.shape[:2], bool)
        for k in np.flatnonzero(inside):
            r, c = v[k] - y1, u[k] - x1
            ref["p0"][r, c], ref["q6"][r, c], ref["valid"][r, c] = p0[k], q6[k], valid[k]
            full[r, c] = True
        for name, want in ref.items():
            got = getattr(tg, name)
            assert got.dtype == want.dtype and np.array_equal(got, want), name
        assert np.array_equal(tg.mask_full, full)
        assert np.array_equal(tg.mask_visib, full & visible[y1:y2 + 1, x1:x2 + 1])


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
