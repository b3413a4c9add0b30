"""SITE: scale-invariant translation estimation (CDPN, GDR-Net, SO-Pose) (torch).

The network predicts (dx, dy, dz): the offset of the projected object centre from the centre
of the zoomed-in crop, in units of the crop size, and the depth divided by the zoom ratio
r = SITE_RES / crop_size. The same crop of an object nearer or farther then asks for the same
numbers.

GDR-Net and SO-Pose take r = out_res / crop_size, with out_res = 64 in all their configs.
sogt's default fixes the 64 (`res`, NetConfig.site_res), so that a smaller output map
(cpu-mini's 24) does not scale δz, and with it the z loss against the others, by 64 / out_res.
"""

from __future__ import annotations

import torch

SITE_RES = 64  # the output resolution of GDR-Net's and SO-Pose's configs


def site_encode(t: torch.Tensor, K: torch.Tensor, center: torch.Tensor, scale: torch.Tensor,
                res: int = SITE_RES) -> torch.Tensor:
    """(B, 3) camera translations (any unit) -> (B, 3) SITE (dx, dy, dz in t's unit).

    K (B, 3, 3) pixels; center (B, 2) crop centre in pixels; scale (B,) crop side in pixels;
    res: the r = res / scale that δz is divided by.
    """
    uvw = (K @ t[:, :, None])[:, :, 0]
    uv = uvw[:, :2] / uvw[:, 2:3]
    dxy = (uv - center) / scale[:, None]
    dz = t[:, 2] / (res / scale)
    return torch.cat([dxy, dz[:, None]], dim=1)


def site_decode(site: torch.Tensor, K: torch.Tensor, center: torch.Tensor, scale: torch.Tensor,
                res: int = SITE_RES) -> torch.Tensor:
    """(B, 3) SITE -> (B, 3) camera translations; the inverse of site_encode."""
    tz = site[:, 2] * (res / scale)
    uv = site[:, :2] * scale[:, None] + center
    ones = torch.ones_like(tz)[:, None]
    ray = torch.linalg.solve(K, torch.cat([uv, ones], dim=1)[:, :, None])[:, :, 0]
    return ray * (tz / ray[:, 2])[:, None]
