"""SO-Pose's losses (paper §3.3; DESIGN.md): L = L_pose + λ1 L_cl-2D + λ2 L_cl-3D + λ3 L_Q1 + λ4 L_Q-def.

Each term is a pure function of tensors, scaled as SO-Pose's and GDR-Net's code scale them
(docs/training.md): map losses are summed over their channels (xyz) or planes (Q0), each a
mean over its own mask. Masked means divide by the mask's count (at least 1), so an empty
mask gives 0 rather than NaN. Lengths are in metres unless noted; the normalised maps are
in [0, 1] box units (sample.normalise).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..gt.selfocc import Q_AXES
from .defaults import DEFAULT_MASK_LOSS

MM = 1e-3


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of `values` (B, C, H, W) or (B, H, W) over mask (same shape or (B, H, W))."""
    if values.dim() == mask.dim() + 1:
        mask = mask[:, None].expand_as(values)
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def xyz_loss(pred: torch.Tensor, gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """L1 of the normalised xyz maps (B, 3, H, W) over the mask (B, H, W), summed over x, y, z."""
    return masked_mean((pred - gt).abs().sum(1), mask)


def mask_loss(logits: torch.Tensor, gt: torch.Tensor, kind: str = DEFAULT_MASK_LOSS) -> torch.Tensor:
    """The visible-mask term of the mask output (B, H, W) against gt in {0, 1}: "bce", binary
    cross-entropy of logits; "l1", the mean absolute difference of the raw output (SO-Pose's
    LMO config, whose mask output is then min-max normalised, never squashed)."""
    if kind == "l1":
        return (logits - gt).abs().mean()
    return F.binary_cross_entropy_with_logits(logits, gt)


def region_loss(logits: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Cross-entropy of the region logits (B, R+1, H, W) against labels (B, H, W) over mask."""
    return masked_mean(F.cross_entropy(logits, labels, reduction="none"), mask)


def point_matching_loss(R_pred: torch.Tensor, R_gt: torch.Tensor, points: torch.Tensor,
                        extent: torch.Tensor) -> torch.Tensor:
    """Mean L1 distance of model points (B, P, 3) rotated by R_pred and R_gt (B, 3, 3), each
    sample's in units of its model's largest extent (B,), in the points' unit (GDR-Net's
    PM_NORM_BY_EXTENT): objects of every size weigh alike."""
    diff = points @ (R_pred - R_gt).transpose(1, 2)
    return (diff.abs().sum(-1).mean(-1) / extent).mean()


def centroid_loss(site_pred: torch.Tensor, site_gt: torch.Tensor) -> torch.Tensor:
    """L1 of the SITE centre offsets (B, 2 of 3)."""
    return (site_pred[:, :2] - site_gt[:, :2]).abs().mean()


def z_loss(site_pred: torch.Tensor, site_gt: torch.Tensor) -> torch.Tensor:
    """L1 of the SITE scale-invariant depth (B, 3rd of 3)."""
    return (site_pred[:, 2] - site_gt[:, 2]).abs().mean()


def q_loss(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """L_Q1: L1 of the normalised Q0 maps (B, 6, H, W): for each plane, its two channels'
    errors over its valid, visible pixels; summed over the three planes."""
    err = (pred - gt).abs()
    return sum(masked_mean(err[:, 2 * a] + err[:, 2 * a + 1], valid[:, 2 * a]) for a in range(3))


def denormalise_p(xyz: torch.Tensor, box_min: torch.Tensor, box_size: torch.Tensor) -> torch.Tensor:
    """(B, 3, H, W) normalised xyz -> model-frame P0 in metres."""
    return (box_min[:, :, None, None] + xyz * box_size[:, :, None, None]) * MM


def denormalise_q(q: torch.Tensor, box_min: torch.Tensor, box_size: torch.Tensor) -> torch.Tensor:
    """(B, 6, H, W) normalised Q channels -> (B, 3, 3, H, W) model-frame Q0_a (a, xyz) in metres,
    with Q0_a[a] = 0 (the point lies on plane a)."""
    axes = list(Q_AXES)
    vals = (box_min[:, axes, None, None] + q * box_size[:, axes, None, None]) * MM
    b, _, h, w = q.shape
    out = q.new_zeros(b, 3, 3, h, w)
    for c, axis in enumerate(axes):
        out[:, c // 2, axis] = vals[:, c]
    return out


def q_def_loss(K, R_gt, t_gt, pred_q, uv, valid, box) -> torch.Tensor:
    """L_Q-def (SO-Pose's Q_def loss): the predicted Q0_a placed with the GT pose,
    Q_a = R Q0_a + t, projects onto the pixel u whose ray it lies on. For each plane a, the mean
    over its valid, visible pixels (those in front of the camera) of |π(Q_a) − u| per image
    axis, in pixels; summed over the planes (divide by f for normalised units). box: Ω as
    (box_min, box_size), each (B, 3) mm."""
    Q = _camera(R_gt, t_gt, denormalise_q(pred_q, *box))  # (B, 3 planes, 3, H, W)
    q_uv, in_front = _project(K, Q)
    err = (q_uv - uv[:, None]).abs().sum(2) / 2.0  # the mean of the two axes, as the reference
    keep = valid[:, 0::2] * in_front
    return sum(masked_mean(err[:, a], keep[:, a]) for a in range(3))


def _camera(R: torch.Tensor, t: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Model points (B, ..., 3, H, W) in metres -> camera frame, same shape."""
    shape = pts.shape
    flat = pts.reshape(shape[0], -1, 3, shape[-2] * shape[-1])
    cam = torch.einsum("bij,bkjn->bkin", R, flat) + t[:, None, :, None]
    return cam.reshape(shape)


def cl3d_loss(R, t, pred_xyz, pred_q, valid, box) -> torch.Tensor:
    """L_cl-3D (Eq. 7 as a residual): for each plane a with normal n_a,
    (R n_a)ᵀt · P − (R n_a)ᵀP · Q_a = 0 in the camera frame, for P = R P0 + t and
    Q_a = R Q0_a + t on one camera ray. Mean norm (m²) over the valid, visible planes."""
    P = _camera(R, t, denormalise_p(pred_xyz, *box))  # (B, 3, H, W)
    Q = _camera(R, t, denormalise_q(pred_q, *box))  # (B, 3 planes, 3, H, W)
    n_cam = R.transpose(1, 2)  # row a = (R n_a)ᵀ
    nt = torch.einsum("baj,bj->ba", n_cam, t)  # (B, 3)
    nP = torch.einsum("baj,bjhw->bahw", n_cam, P)  # (B, 3, H, W)
    resid = nt[:, :, None, None, None] * P[:, None] - nP[:, :, None] * Q
    return masked_mean(resid.norm(dim=2), valid[:, 0::2])


MIN_DEPTH = 1e-4  # m: points nearer the camera plane, or behind it, do not project


def _project(K: torch.Tensor, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera points (B, ..., 3, H, W) -> pixels (B, ..., 2, H, W), and whether each point lies
    in front of the camera (B, ..., H, W) as 0/1; the pixels of the others are meaningless."""
    shape = pts.shape
    flat = pts.reshape(shape[0], -1, 3, shape[-2] * shape[-1])
    uvw = torch.einsum("bij,bkjn->bkin", K, flat)
    z = uvw[:, :, 2:3]
    in_front = z > MIN_DEPTH
    uv = uvw[:, :, :2] / torch.where(in_front, z, torch.ones_like(z))
    return uv.reshape(shape[:-3] + (2,) + shape[-2:]), in_front[:, :, 0].reshape(shape[:-3] + shape[-2:]).to(pts.dtype)


def cl2d_loss(K, R, t, pred_xyz, pred_q, uv, valid, box) -> torch.Tensor:
    """L_cl-2D: P and each Q_a project to one pixel, the pixel u whose ray they lie on:
    |π(P) − π(Q_a)| + |π(Q_a) − u|, in pixels (λ1 = 1/f brings it to normalised units), over
    the valid, visible planes whose P and Q_a lie in front of the camera."""
    P = _camera(R, t, denormalise_p(pred_xyz, *box))
    Q = _camera(R, t, denormalise_q(pred_q, *box))
    p_uv, p_front = _project(K, P)  # (B, 2, H, W), (B, H, W)
    q_uv, q_front = _project(K, Q)  # (B, 3, 2, H, W), (B, 3, H, W)
    err = (p_uv[:, None] - q_uv).abs().sum(2) + (q_uv - uv[:, None]).abs().sum(2)
    return masked_mean(err, valid[:, 0::2] * q_front * p_front[:, None])
