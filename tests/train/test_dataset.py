"""The training data pipeline: DZI keeps P/Q collinear, its boxes' jitter stays in bounds,
samples are deterministic under a seed and the same for any worker count, and shards give
the same samples as the scene folders."""

import glob
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sogt.train.dataset import ObjectTable, SceneDataset, ShardDataset  # noqa: E402
from sogt.train.loop import EpochSampler, ShuffleBuffer, _as_is  # noqa: E402
from sogt.gt import Q_AXES  # noqa: E402
from sogt.train.sample import SampleConfig  # noqa: E402
from sogt.gt.dzi import zoom_box  # noqa: E402

CFG = SampleConfig(in_res=128, out_res=32, augment=True)


@pytest.fixture(scope="module")
def table(rendered):
    return ObjectTable.from_models(rendered / "models", n_regions=16)


def all_samples(ds):
    return [s for i in range(len(ds)) for s in ds[i]]


def test_dzi_keeps_p_and_q_collinear_with_the_camera(rendered, table):
    ds = SceneDataset(rendered, "train_pbr", table, CFG, seed=5)
    checked = 0
    for s in all_samples(ds):
        lo, size = s["box_min"].astype(float), s["box_size"].astype(float)
        R, t = s["R"].astype(float), s["t"].astype(float) * 1000.0
        o0 = -R.T @ t
        full = s["mask_full"] > 0
        P = lo[:, None, None] + s["xyz"] * size[:, None, None]
        axes = list(Q_AXES)
        Qv = lo[axes][:, None, None] + s["q"] * size[axes][:, None, None]
        for a in range(3):
            ok = s["q_valid"][2 * a] > 0
            assert not (ok & ~full).any()
            if not ok.any():
                continue
            q = np.zeros((3, ok.sum()))
            q[Q_AXES[2 * a]], q[Q_AXES[2 * a + 1]] = Qv[2 * a][ok], Qv[2 * a + 1][ok]
            d_p = P[:, ok] - o0[:, None]
            d_q = q - o0[:, None]
            cross = np.cross(d_p.T, d_q.T)
            # float32 maps in box units: ~1e-6 relative.
            rel = np.linalg.norm(cross, axis=1) / (np.linalg.norm(d_p, axis=0) * np.linalg.norm(d_q, axis=0))
            assert rel.max() < 1e-5
            assert (np.einsum("ij,ij->j", d_p, d_q) > 0).all()  # same side of the camera
            checked += ok.sum()
    assert checked > 500


def test_crop_mask_is_the_visible_mask_at_the_crop_pixels(rendered, table):
    """The mask that background replacement keeps: the instance's visible mask PNG read at
    each input pixel's BOP centre, cx - s/2 + (j + 0.5) s / res, rounded (outside: False)."""
    import imageio.v3 as iio

    ds = SceneDataset(rendered, "train_pbr", table, CFG, seed=3)
    samples = all_samples(ds)
    for s in samples:
        scene_id, im_id, gt_id, _ = (int(v) for v in s["ids"])
        mask = iio.imread(rendered / "train_pbr" / f"{scene_id:06d}" / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png") > 0
        j = np.arange(CFG.in_res)
        cx, cy = (float(v) for v in s["center"])
        xs = np.rint(cx - s["scale"] / 2 + (j + 0.5) * s["scale"] / CFG.in_res).astype(int)
        ys = np.rint(cy - s["scale"] / 2 + (j + 0.5) * s["scale"] / CFG.in_res).astype(int)
        want = np.zeros((CFG.in_res, CFG.in_res), bool)
        inside_y, inside_x = (ys >= 0) & (ys < mask.shape[0]), (xs >= 0) & (xs < mask.shape[1])
        want[np.ix_(inside_y, inside_x)] = mask[np.ix_(ys[inside_y], xs[inside_x])]
        assert np.array_equal(s["crop_mask"], want)
    assert sum(s["crop_mask"].sum() for s in samples) > 1000


def test_recomputed_and_precomputed_q_agree(rendered, table):
    a = all_samples(SceneDataset(rendered, "train_pbr", table, SampleConfig(128, 32, False)))
    b = all_samples(SceneDataset(rendered, "train_pbr", table, SampleConfig(128, 32, False, "precomputed")))
    for x, y in zip(a, b):
        assert np.array_equal(x["q_valid"], y["q_valid"])
        assert np.abs(x["q"] - y["q"]).max() < 1e-5


def test_zoom_box_jitter_bounds():
    rng = np.random.default_rng(0)
    for _ in range(200):
        c, s = zoom_box([100, 50, 40, 20], rng, (640, 480))
        assert abs(c[0] - 120) <= 0.25 * 40 + 0.5 and abs(c[1] - 60) <= 0.25 * 20 + 0.5
        assert round(40 * 1.5 * 0.75) <= s <= round(40 * 1.5 * 1.25) and s == int(s)
        assert np.array_equal(c - (s - 1) / 2, np.round(c - (s - 1) / 2))  # whole pixels
    c, s = zoom_box([100, 50, 40, 20], None, (640, 480))
    assert np.abs(c - [120, 60]).max() <= 0.5 and s == 60.0


def test_same_seed_same_samples_for_any_worker_count(rendered, table):
    ds = SceneDataset(rendered, "train_pbr", table, CFG, seed=3)
    sampler = EpochSampler(len(ds), seed=3)

    def stream(workers):
        loader = torch.utils.data.DataLoader(ds, batch_size=None, sampler=sampler, num_workers=workers,
                                             collate_fn=_as_is)
        return [s for item in loader for s in item]

    one, two = stream(0), stream(2)
    assert len(one) == len(two) == ds.n_instances
    for x, y in zip(one, two):
        assert all(np.array_equal(x[k], y[k]) for k in x)
    other = SceneDataset(rendered, "train_pbr", table, CFG, seed=4)
    assert not np.array_equal(other[0][0]["rgb"], ds[0][0]["rgb"])


def test_shuffle_buffer_is_deterministic_and_uses_each_sample_once():
    lists = [[(i, j) for j in range(n)] for i, n in enumerate([5, 9, 3, 12, 7, 6])]
    a = list(ShuffleBuffer(4, np.random.default_rng(1), buffer_batches=2).batches(lists))
    b = list(ShuffleBuffer(4, np.random.default_rng(1), buffer_batches=2).batches(lists))
    assert a == b and all(len(x) == 4 for x in a)
    flat = [s for x in a for s in x]
    assert len(flat) == len(set(flat)) == 40  # 42 samples, the last 2 do not fill a batch
    assert sum(len({s[0] for s in x}) > 1 for x in a) >= len(a) // 2  # batches mix images


def test_shuffle_buffer_state_resumes_the_same_batches(tmp_path):
    """Batches dealt after a save/load of the buffer's state (torch's weights_only reader)
    are those an uninterrupted buffer deals, through the end-of-stream drain too."""
    from sogt.train.loop import image_stream

    images = [[{"ids": np.array([i, k]), "x": np.float32(i + k / 10)} for k in range(i % 9 + 1)] for i in range(30)]
    ids = lambda batches: [[tuple(s["ids"]) for s in b] for b in batches]  # noqa: E731
    whole = ids(ShuffleBuffer(5, np.random.default_rng(3), 2).batches(iter(images)))
    for stop in range(1, len(whole)):  # after every batch, those of the drain too
        buffer, consumed, first = ShuffleBuffer(5, np.random.default_rng(3), 2), [0], []
        for batch in buffer.batches(image_stream(iter(images), consumed)):
            first.append(batch)
            if len(first) == stop:
                break
        torch.save({"shuffle": buffer.state()}, tmp_path / "s.pt")
        state = torch.load(tmp_path / "s.pt", weights_only=True)["shuffle"]
        rest = ShuffleBuffer.from_state(5, state, 2).batches(iter(images[consumed[0]:]))
        assert ids(first) + ids(rest) == whole, stop


def test_shards_give_the_same_samples_as_scene_folders(rendered, table):
    scene = all_samples(SceneDataset(rendered, "train_pbr", table, CFG, seed=2))
    shards = [s for item in ShardDataset(sorted(glob.glob(str(rendered / "wds" / "shard-*.tar"))), table, CFG, seed=2)
              for s in item]
    key = lambda s: tuple(s["ids"])  # noqa: E731
    assert sorted(map(key, scene)) == sorted(map(key, shards))
    by_key = {key(s): s for s in shards}
    for s in scene:
        t = by_key[key(s)]
        assert all(np.array_equal(s[k], t[k]) for k in ("rgb", "xyz", "q", "mask_visib", "region"))


def test_shards_of_the_sopose_layout_give_the_same_samples(rendered, table, tmp_path):
    """A shard whose targets are SO-Pose's pickles (--layout sopose) trains like one with
    EXRs: the same instances, the same masks, P0 to float16's precision."""
    import io
    import tarfile

    from sogt.bop.wds import read_shard

    sources = sorted(glob.glob(str(rendered / "wds" / "shard-*.tar")))
    stripped = []
    for src in sources:
        dst = tmp_path / Path(src).name
        with tarfile.open(dst, "w") as tar:
            for key, record in read_shard(src):
                for suffix, data in record.items():
                    if not suffix.startswith("target_"):
                        info = tarfile.TarInfo(f"{key}.{suffix}")
                        info.size = len(data)
                        tar.addfile(info, io.BytesIO(data))
        stripped.append(str(dst))
    cfg = SampleConfig(in_res=128, out_res=32, augment=False)
    exr = {tuple(s["ids"]): s for item in ShardDataset(sources, table, cfg, seed=2) for s in item}
    pkl = {tuple(s["ids"]): s for item in ShardDataset(stripped, table, cfg, seed=2) for s in item}
    assert exr.keys() == pkl.keys() and len(exr) > 5
    for key, s in exr.items():
        t = pkl[key]
        assert np.array_equal(s["mask_visib"], t["mask_visib"]) and np.array_equal(s["rgb"], t["rgb"])
        assert np.abs(s["xyz"] - t["xyz"]).max() < 2e-3  # box units: float16 metres in the pickles


def test_the_loss_mask_is_the_chosen_mask_and_region_labels_cover_it(rendered, table):
    """loss_mask "full" weighs the xyz and region losses over the whole silhouette (SO-Pose),
    "visible" over the visible part; region labels exist exactly where the loss mask is,
    and Q0 stays supervised at visible pixels only either way."""
    occluded = 0
    for kind, key in (("full", "mask_full"), ("visible", "mask_visib")):
        cfg = SampleConfig(in_res=128, out_res=32, augment=False, loss_mask=kind, erosion="output")
        for s in all_samples(SceneDataset(rendered, "train_pbr", table, cfg)):
            assert np.array_equal(s["loss_mask"], s[key])
            assert np.array_equal(s["region"] > 0, s[key] > 0)
            assert not (s["q_valid"].any(0) & (s["mask_visib"] == 0)).any()
            occluded += int(((s["mask_full"] > 0) & (s["mask_visib"] == 0)).sum())
    assert occluded > 0  # the two choices differ on these renders


def test_augmentation_strength_scales_the_dzi_jitter():
    """Strength 0.5 halves DZI's shift and scale ranges: the same draws, half the offset."""
    box, wh = [100, 50, 40, 20], (640, 480)
    c0, s0 = zoom_box(box, None, wh)
    for k in range(20):
        c1, s1 = zoom_box(box, np.random.default_rng(k), wh)
        ch, sh = zoom_box(box, np.random.default_rng(k), wh, 0.125, 0.125)
        # snapping to whole pixels moves each by at most half a pixel
        assert np.abs((ch - c0) - (c1 - c0) / 2).max() <= 1.0
        assert abs((sh - s0) - (s1 - s0) / 2) <= 1.0
