"""train.objective: the decoded pose of a perfect network is the GT, the total is the
documented weighted sum of its terms, the switches and L_cl's start drop terms, and L_pm's
units; on a small synthetic batch."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from scipy.spatial.transform import Rotation  # noqa: E402

from conftest import LM_K  # noqa: E402
from sogt.train import losses  # noqa: E402
from sogt.train.objective import LossWeights, crop_coords, decode_pose, gt_pose_params, pose_terms, total_loss  # noqa: E402

B, S, REGIONS = 3, 4, 5


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread for these tiny tensors, given back after the module: set at import,
    it held for the whole session and ran every later training test on one core."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def synthetic_batch(seed=0, dtype=torch.float64) -> dict:
    """B instances of two objects ~0.8 m away, their crops around the projected centres, and
    random dense targets (the objective's sums do not need them consistent)."""
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    R = torch.as_tensor(Rotation.random(B, random_state=seed).as_matrix(), dtype=dtype)
    t = torch.as_tensor(np.c_[rng.uniform(-0.1, 0.1, (B, 2)), rng.uniform(0.6, 1.0, B)], dtype=dtype)
    K = torch.as_tensor(LM_K, dtype=dtype).expand(B, 3, 3).clone()
    uvw = (K @ t[:, :, None])[:, :, 0]
    center = uvw[:, :2] / uvw[:, 2:] + torch.randn(B, 2, generator=gen, dtype=dtype) * 3
    scale = torch.tensor([80.0, 120.0, 100.0], dtype=dtype)
    ramp = (torch.arange(S, dtype=dtype) + 0.5) / S - 0.5
    uv = torch.stack(torch.broadcast_tensors(ramp[None, None, :], ramp[None, :, None]), 1) * scale[:, None, None, None]
    uv = uv + center[:, :, None, None]

    def rand(*shape):
        return torch.rand(*shape, generator=gen, dtype=dtype)

    mask = (rand(B, S, S) > 0.3).to(dtype)
    return {"R": R, "t": t, "K": K, "center": center, "scale": scale, "uv": uv,
            "box_min": torch.tensor([[-50.0, -40.0, -30.0], [-20.0, -20.0, -60.0], [-50.0, -40.0, -30.0]], dtype=dtype),
            "box_size": torch.tensor([[100.0, 80.0, 60.0], [40.0, 40.0, 120.0], [100.0, 80.0, 60.0]], dtype=dtype),
            "obj_index": torch.tensor([0, 1, 0]), "xyz": rand(B, 3, S, S), "q": rand(B, 6, S, S),
            "q_valid": (rand(B, 6, S, S) > 0.2).to(dtype), "mask_visib": mask, "loss_mask": mask,
            "region": torch.randint(0, REGIONS + 1, (B, S, S), generator=gen)}


def points(dtype=torch.float64) -> torch.Tensor:
    """(2, 6, 3) model points of the two objects, metres."""
    return torch.as_tensor(np.random.default_rng(9).uniform(-0.05, 0.05, (2, 6, 3)), dtype=dtype)


def perfect_pose(batch: dict, seed=1) -> dict:
    """Outputs whose pose is the GT's and whose maps are off it."""
    gen = torch.Generator().manual_seed(seed)
    rot6d, site = gt_pose_params(batch)
    dtype = batch["xyz"].dtype
    return {"rot6d": rot6d, "site": site,
            "xyz": batch["xyz"] + 0.1 * torch.randn(B, 3, S, S, generator=gen, dtype=dtype),
            "q": batch["q"] + 0.1 * torch.randn(B, 6, S, S, generator=gen, dtype=dtype),
            "mask": torch.randn(B, S, S, generator=gen, dtype=dtype),
            "region": torch.randn(B, REGIONS + 1, S, S, generator=gen, dtype=dtype)}


def test_decoded_gt_pose_is_the_gt():
    batch = synthetic_batch()
    R, t = decode_pose(perfect_pose(batch), batch)
    torch.testing.assert_close(R, batch["R"], atol=1e-10, rtol=0)
    torch.testing.assert_close(t, batch["t"], atol=1e-12, rtol=0)
    _, t_off = decode_pose({**perfect_pose(batch), "site": gt_pose_params(batch)[1] + 0.01}, batch)
    assert not torch.allclose(t_off, batch["t"], atol=1e-4)
    # At another SITE res too; read at the wrong one, the depth is off by the ratio.
    at_24 = {**perfect_pose(batch), "site": gt_pose_params(batch, 24)[1]}
    torch.testing.assert_close(decode_pose(at_24, batch, 24)[1], batch["t"], atol=1e-12, rtol=0)
    torch.testing.assert_close(decode_pose(at_24, batch)[1][:, 2], batch["t"][:, 2] * 64 / 24, atol=1e-12, rtol=0)
    _, _, terms = pose_terms(at_24, batch, points(), site_res=24)
    assert float(terms["z"]) < 1e-12 and float(terms["centroid"]) < 1e-12


def test_crop_coords_by_hand():
    """The output pixel at the crop's centre is at 0.5, half a crop to the right at 1.0."""
    batch = {"center": torch.tensor([[100.0, 50.0]]), "scale": torch.tensor([40.0]),
             "uv": torch.tensor([[[[100.0, 120.0, 80.0]], [[50.0, 30.0, 70.0]]]])}  # (1, 2, 1, 3)
    np.testing.assert_allclose(crop_coords(batch).numpy(), [[[[0.5, 1.0, 0.0]], [[0.5, 0.0, 1.0]]]])


@pytest.mark.parametrize("weights", [LossWeights(), LossWeights(cl_2d=2.0, cl_3d=3.0, q=4.0, q_def=5.0)])
def test_the_total_is_the_weighted_sum_of_the_terms(weights):
    """λ1/f L_cl-2D + λ2 L_cl-3D + λ3 L_Q1 + λ4/f L_Q-def, the other terms at weight 1, with f
    the batch's mean focal length."""
    batch = synthetic_batch(2)
    out = perfect_pose(batch)
    out["rot6d"] = out["rot6d"] + 0.2  # every term off its minimum
    out["site"] = out["site"] + 0.01
    total, terms = total_loss(out, batch, points(), weights, progress=1.0)
    assert set(terms) == {"xyz", "mask", "region", "pm", "centroid", "z", "q1", "q_def", "cl2d", "cl3d"}
    assert all(v > 0 for v in terms.values())
    f = float(batch["K"][:, 0, 0].mean())
    want = (sum(terms[k] for k in ("xyz", "mask", "region", "pm", "centroid", "z")) + weights.q * terms["q1"]
            + weights.q_def / f * terms["q_def"] + weights.cl_2d / f * terms["cl2d"] + weights.cl_3d * terms["cl3d"])
    assert float(total) == pytest.approx(want, rel=1e-12)
    # The terms are the losses module's own, on the decoded pose.
    assert terms["xyz"] == pytest.approx(float(losses.xyz_loss(out["xyz"], batch["xyz"], batch["loss_mask"])))
    assert terms["mask"] == pytest.approx(float(losses.mask_loss(out["mask"], batch["mask_visib"], weights.mask_loss)))


def test_lmo_weights_are_the_defaults():
    w = LossWeights()
    assert (w.cl_2d, w.cl_3d, w.q, w.q_def, w.cl_start) == (1.0, 10.0, 1.0, 10.0, 0.2)
    assert w.use_q and w.use_cl and not w.pm_norm_by_extent


def test_switches_drop_terms():
    batch = synthetic_batch()
    out = perfect_pose(batch)
    w = LossWeights()
    _, early = total_loss(out, batch, points(), w, progress=0.1)
    assert "cl2d" not in early and "cl3d" not in early and "q1" in early  # L_cl joins after 20% of training
    _, start = total_loss(out, batch, points(), w, progress=w.cl_start)
    assert {"cl2d", "cl3d"} <= set(start)  # from cl_start on
    _, no_cl = total_loss(out, batch, points(), LossWeights(use_cl=False), progress=0.9)
    assert "cl2d" not in no_cl and "q_def" in no_cl
    _, no_q = total_loss(out, batch, points(), LossWeights(use_q=False), progress=0.9)
    assert not {"q1", "q_def", "cl2d", "cl3d"} & set(no_q)
    out.pop("q")  # a network without the Q0 head
    _, headless = total_loss(out, batch, points(), w, progress=0.9)
    assert set(headless) == {"xyz", "mask", "region", "pm", "centroid", "z"}


def test_point_matching_in_metres_is_the_extent_normalised_term_times_the_extent():
    """pm_norm_by_extent=False (SO-Pose's LMO config): L_pm in metres; per sample it is the
    normalised term times the object's largest extent."""
    batch = synthetic_batch()
    out = perfect_pose(batch)
    out["rot6d"] = out["rot6d"] + 0.3  # off the GT
    for k in range(B):
        one = {key: v[k:k + 1] for key, v in batch.items()}
        mine = {key: v[k:k + 1] for key, v in out.items()}
        _, _, normed = pose_terms(mine, one, points())
        _, _, metres = pose_terms(mine, one, points(), norm_by_extent=False)
        extent = float(one["box_size"].amax(1)[0]) * losses.MM
        assert float(normed["pm"]) > 0
        assert float(metres["pm"]) == pytest.approx(float(normed["pm"]) * extent, rel=1e-12)
    # total_loss follows LossWeights.pm_norm_by_extent.
    _, by_extent = total_loss(out, batch, points(), LossWeights(pm_norm_by_extent=True), 1.0)
    _, in_metres = total_loss(out, batch, points(), LossWeights(), 1.0)
    assert by_extent["pm"] == pytest.approx(float(pose_terms(out, batch, points())[2]["pm"]))
    assert in_metres["pm"] == pytest.approx(float(pose_terms(out, batch, points(), False)[2]["pm"]))
