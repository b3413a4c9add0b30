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
