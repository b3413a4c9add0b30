"""The full training objective: decode the network's pose, and weigh SO-Pose's loss terms."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from . import losses
from .defaults import DEFAULT_MASK_LOSS
from .rotation import allo_to_ego, ego_to_allo, matrix_to_rot6d, rot6d_to_matrix
from .site import SITE_RES, site_decode, site_encode


@dataclass(frozen=True)
class LossWeights:
    """SO-Pose's LMO weights: λ1 = 1/f for L_cl-2D (f the batch's mean focal length), λ2 = 10
    for L_cl-3D, λ3 = 1 for L_Q1, λ4 = 10/f for L_Q-def, 1 for each term of L_pose;
    cl_start: the fraction of training after which L_cl joins (20%). use_q / use_cl switch the
    Q and consistency terms off (ablations); pm_norm_by_extent: divide L_pm by the object's
    largest extent (GDR-Net's LM config) rather than take it in metres (SO-Pose's LMO config);
    mask_loss: the visible-mask term's kind (losses.mask_loss)."""

    cl_2d: float = 1.0
    cl_3d: float = 10.0
    q: float = 1.0
    q_def: float = 10.0
    cl_start: float = 0.2
    use_q: bool = True
    use_cl: bool = True
    pm_norm_by_extent: bool = False  # SO-Pose's LMO config; level with True on the duck set
    mask_loss: str = DEFAULT_MASK_LOSS  # MASK_LOSSES


def crop_coords(batch: dict) -> torch.Tensor:
    """(B, 2, S, S) the output pixels' positions in their crop, in [0, 1]: Patch-PnP's 2D input,
    scale-invariant like SITE."""
    return (batch["uv"] - batch["center"][:, :, None, None]) / batch["scale"][:, None, None, None] + 0.5


def decode_pose(out: dict, batch: dict, site_res: int = SITE_RES) -> tuple[torch.Tensor, torch.Tensor]:
    """Egocentric R (B, 3, 3) and t (B, 3) metres from the network's rot6d and SITE (its δz
    at NetConfig.site_res)."""
    t = site_decode(out["site"], batch["K"], batch["center"], batch["scale"], site_res)
    return allo_to_ego(rot6d_to_matrix(out["rot6d"]), t), t


def gt_pose_params(batch: dict, site_res: int = SITE_RES) -> tuple[torch.Tensor, torch.Tensor]:
    """The GT's allocentric rot6d (B, 6) and SITE (B, 3): what a perfect network outputs."""
    site = site_encode(batch["t"], batch["K"], batch["center"], batch["scale"], site_res)
    return matrix_to_rot6d(ego_to_allo(batch["R"], batch["t"])), site


def pose_terms(out: dict, batch: dict, points: torch.Tensor, norm_by_extent: bool = True,
               site_res: int = SITE_RES) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """L_pose's terms (pm, centroid, z) of the network's rot6d and SITE, with the decoded R
    (B, 3, 3) and t (B, 3) metres. points (O, P, 3) model points in metres; norm_by_extent:
    L_pm in units of each object's largest extent, else in metres; site_res: NetConfig's."""
    R, t = decode_pose(out, batch, site_res)
    _, site_gt = gt_pose_params(batch, site_res)
    extent = batch["box_size"].amax(1) * losses.MM if norm_by_extent else torch.ones_like(batch["box_size"][:, 0])
    terms = {
        "pm": losses.point_matching_loss(R, batch["R"], points[batch["obj_index"]], extent),
        "centroid": losses.centroid_loss(out["site"], site_gt),
        "z": losses.z_loss(out["site"], site_gt),
    }
    return R, t, terms


def total_loss(out: dict, batch: dict, points: torch.Tensor, weights: LossWeights,
               progress: float, site_res: int = SITE_RES) -> tuple[torch.Tensor, dict]:
    """(scalar loss, {term: float}) for one batch. points (O, P, 3) model points in metres;
    progress: the fraction of training done (for L_cl's start); site_res: NetConfig's."""
    R, t, pose = pose_terms(out, batch, points, weights.pm_norm_by_extent, site_res)
    focal = batch["K"][:, 0, 0].mean()
    mask, loss_mask = batch["mask_visib"], batch["loss_mask"]
    terms = {
        "xyz": losses.xyz_loss(out["xyz"], batch["xyz"], loss_mask),
        "mask": losses.mask_loss(out["mask"], mask, weights.mask_loss),
        "region": losses.region_loss(out["region"], batch["region"], loss_mask),
        **pose,
    }
    total = sum(terms.values())
    if weights.use_q and "q" in out:
        valid = batch["q_valid"] * loss_mask[:, None]
        terms["q1"] = losses.q_loss(out["q"], batch["q"], valid)
        box = (batch["box_min"], batch["box_size"])
        terms["q_def"] = losses.q_def_loss(batch["K"], batch["R"], batch["t"], out["q"], batch["uv"], valid, box)
        total = total + weights.q * terms["q1"] + weights.q_def / focal * terms["q_def"]
        if weights.use_cl and progress >= weights.cl_start:
            terms["cl2d"] = losses.cl2d_loss(batch["K"], R, t, out["xyz"], out["q"], batch["uv"], valid, box)
            terms["cl3d"] = losses.cl3d_loss(R, t, out["xyz"], out["q"], valid, box)
            total = total + weights.cl_2d / focal * terms["cl2d"] + weights.cl_3d * terms["cl3d"]
    return total, {k: float(v.detach()) for k, v in terms.items()}
