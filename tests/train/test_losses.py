"""train.losses: every loss term is ~0 at the GT, positive off it, and passes gradients; Eq. 7
and the 2D consistency hold on GT targets. (The objective's weighing: test_objective.py.)"""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from sogt.train import losses  # noqa: E402
from sogt.train.dataset import ObjectTable, SceneDataset  # noqa: E402
from sogt.train.loop import collate  # noqa: E402
from sogt.train.objective import LossWeights, gt_pose_params, total_loss  # noqa: E402
from sogt.train.sample import SampleConfig  # noqa: E402

RES = SampleConfig(in_res=128, out_res=32, augment=False)


@pytest.fixture(scope="module")
def batch(rendered):
    table = ObjectTable.from_models(rendered / "models", n_regions=16)
    ds = SceneDataset(rendered, "train_pbr", table, RES)
    samples = [s for i in range(len(ds)) for s in ds[i]]
    b = collate(samples)
    b["points"] = torch.as_tensor(table.points * 1e-3, dtype=torch.float32)
    return b


def gt_outputs(b, n_regions=16, mask_loss=LossWeights.mask_loss):
    """A perfect network's outputs: the mask is the mask itself under L1, confident logits under BCE."""
    rot6d, site = gt_pose_params(b)
    region = torch.nn.functional.one_hot(b["region"], n_regions + 1).permute(0, 3, 1, 2).float() * 30.0
    mask = b["mask_visib"].clone() if mask_loss == "l1" else (b["mask_visib"] * 2 - 1) * 30.0
    return {"xyz": b["xyz"].clone(), "q": b["q"].clone(), "mask": mask, "region": region, "rot6d": rot6d, "site": site}


def test_eq7_and_2d_consistency_hold_on_gt_targets(batch):
    b = batch
    valid = b["q_valid"]
    assert valid.sum() > 100
    l3 = losses.cl3d_loss(b["R"], b["t"], b["xyz"], b["q"], valid, (b["box_min"], b["box_size"]))
    l2 = losses.cl2d_loss(b["K"], b["R"], b["t"], b["xyz"], b["q"], b["uv"], valid, (b["box_min"], b["box_size"]))
    # float32 maps of points ~1 m away: residuals at rounding level (m² and pixels).
    assert float(l3) < 1e-6
    assert float(l2) < 0.02
    # A wrong pose breaks both.
    t_off = b["t"] + torch.tensor([0.01, 0.0, 0.0])
    assert float(losses.cl3d_loss(b["R"], t_off, b["xyz"], b["q"], valid, (b["box_min"], b["box_size"]))) > 100 * max(float(l3), 1e-9)
    assert float(losses.cl2d_loss(b["K"], b["R"], t_off, b["xyz"], b["q"], b["uv"], valid, (b["box_min"], b["box_size"]))) > 1.0


def test_each_term_is_minimal_at_gt_and_positive_off_it_with_gradients(batch):
    b = batch
    w = LossWeights()
    _, terms = total_loss(gt_outputs(b), b, b["points"], w, progress=1.0)
    assert set(terms) == {"xyz", "mask", "region", "pm", "centroid", "z", "q1", "q_def", "cl2d", "cl3d"}
    for name, value in terms.items():
        assert value < (0.02 if name in ("cl2d", "q_def") else 1e-5), (name, value)  # pixels: float32 rounding
    # Perturb each output in turn: the terms that read it rise, and gradients reach it.
    affects = {"xyz": ["xyz", "cl3d", "cl2d"], "q": ["q1", "q_def", "cl3d", "cl2d"], "mask": ["mask"],
               "region": ["region"], "rot6d": ["pm"], "site": ["centroid", "z", "pm"]}
    gen = torch.Generator().manual_seed(0)
    for key, names in affects.items():
        out = gt_outputs(b)
        noise = 0.05 * torch.randn(out[key].shape, generator=gen)
        # Logits: replace the confident GT ones by uninformative ones.
        out[key] = (noise if key in ("mask", "region") else out[key] + noise).requires_grad_(True)
        loss, t = total_loss(out, b, b["points"], w, progress=1.0)
        for name in names:
            assert t[name] > 1e-4, (key, name, t[name])
        loss.backward()
        assert out[key].grad is not None and out[key].grad.abs().sum() > 0, key


def test_masked_mean_of_empty_mask_is_zero():
    v = torch.ones(2, 3, 4, 4, requires_grad=True)
    assert float(losses.masked_mean(v, torch.zeros(2, 4, 4)).detach()) == 0.0


def test_point_matching_is_the_mean_l1_of_rotated_points_in_extents():
    pts = torch.tensor([[[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]]]).repeat(2, 1, 1)
    R = torch.eye(3)[None].repeat(2, 1, 1)
    Rz = torch.tensor([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]]).repeat(2, 1, 1)
    # (0.1,0,0) -> (0,0.1,0): L1 0.2; (0,0.2,0) -> (-0.2,0,0): L1 0.4; mean 0.3 m, which is
    # 1.5 extents of 0.2 m and 0.5 of 0.6 m: the batch's mean 1.0.
    assert np.isclose(float(losses.point_matching_loss(Rz, R, pts, torch.tensor([0.2, 0.6]))), 1.0)


def test_map_losses_sum_their_channels_and_planes_as_the_reference():
    """By hand: xyz errors 0.1, 0.2, 0.3 in x, y, z over the mask give 0.6 (the reference's
    three per-channel means), not their mean 0.2. Q0: plane a's two channels err by a + 1
    and 2(a + 1) hundredths over its own pixels, whatever the other planes' counts: 0.03 +
    0.06 + 0.09."""
    gt = torch.zeros(2, 3, 4, 4)
    pred = gt + torch.tensor([0.1, 0.2, 0.3])[None, :, None, None]
    mask = torch.zeros(2, 4, 4)
    mask[0, :2] = 1.0
    assert np.isclose(float(losses.xyz_loss(pred, gt, mask)), 0.6)
    q_pred = torch.zeros(2, 6, 4, 4)
    valid = torch.zeros(2, 6, 4, 4)
    for a in range(3):
        q_pred[:, 2 * a] = 0.01 * (a + 1)
        q_pred[:, 2 * a + 1] = 0.02 * (a + 1)
        valid[0, 2 * a:2 * a + 2, : a + 1] = 1.0  # 4, 8 and 12 pixels
    assert np.isclose(float(losses.q_loss(q_pred, torch.zeros_like(q_pred), valid)), 0.18)


def test_the_mask_terms_by_hand():
    """bce: -log sigmoid(2) on a mask pixel, -log(1 - sigmoid(-1)) off it; l1 (SO-Pose's LMO):
    the raw output's mean distance, |2 - 1| and |-1 - 0|, with no squashing."""
    out, gt = torch.tensor([[[2.0, -1.0]]]), torch.tensor([[[1.0, 0.0]]])
    bce = (np.log1p(np.exp(-2.0)) + np.log1p(np.exp(-1.0))) / 2
    assert np.isclose(float(losses.mask_loss(out, gt, "bce")), bce)
    assert np.isclose(float(losses.mask_loss(out, gt, "l1")), 1.0)


def _reprojection_reference(K, R, t, q_pts, uv, valid):
    """Per pixel and plane, as SO-Pose's Q_def loss: project R Q0_a + t, mean |π − u| of the
    two axes; per plane the mean over its pixels in front of the camera; summed over planes."""
    total = 0.0
    B, _, _, H, W = q_pts.shape
    for a in range(3):
        errs = []
        for b in range(B):
            for i in range(H):
                for j in range(W):
                    if valid[b, 2 * a, i, j] == 0:
                        continue
                    X = R[b] @ q_pts[b, a, :, i, j] + t[b]
                    if X[2] <= 1e-4:
                        continue
                    p = K[b] @ X
                    errs.append((abs(p[0] / p[2] - uv[b, 0, i, j]) + abs(p[1] / p[2] - uv[b, 1, i, j])) / 2)
        total += np.mean(errs) if errs else 0.0
    return total


def test_q_def_is_the_reprojection_of_the_predicted_q0_with_the_gt_pose(batch):
    b = batch
    # At the GT the predicted Q0 lies on its pixel's ray: no error (float32 maps, ~1 m away).
    gt = losses.q_def_loss(b["K"], b["R"], b["t"], b["q"], b["uv"], b["q_valid"], (b["box_min"], b["box_size"]))
    assert float(gt) < 0.02
    gen = torch.Generator().manual_seed(1)
    q = (b["q"] + 0.05 * torch.randn(b["q"].shape, generator=gen)).double()
    n = 3
    args = [x[:n].double() for x in (b["K"], b["R"], b["t"])]
    got = losses.q_def_loss(*args, q[:n], b["uv"][:n].double(), b["q_valid"][:n],
                            (b["box_min"][:n].double(), b["box_size"][:n].double()))
    q_pts = losses.denormalise_q(q[:n], b["box_min"][:n].double(), b["box_size"][:n].double()).numpy()
    want = _reprojection_reference(*[x.numpy() for x in args], q_pts, b["uv"][:n].double().numpy(),
                                   b["q_valid"][:n].numpy())
    assert float(got) > 1.0 and np.isclose(float(got), want, rtol=1e-9)


def test_points_behind_the_camera_are_left_out_of_the_2d_terms(batch):
    """A pose that puts the object behind the camera: no pixel projects, so L_cl-2D and L_Q-def
    have nothing to measure (0), where clamping z would give errors of 1e6 pixels."""
    b = batch
    t_behind = b["t"] * torch.tensor([1.0, 1.0, -1.0])
    cl2d = losses.cl2d_loss(b["K"], b["R"], t_behind, b["xyz"], b["q"], b["uv"], b["q_valid"], (b["box_min"], b["box_size"]))
    qdef = losses.q_def_loss(b["K"], b["R"], t_behind, b["q"], b["uv"], b["q_valid"], (b["box_min"], b["box_size"]))
    assert float(cl2d) == 0.0 and float(qdef) == 0.0
