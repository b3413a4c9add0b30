"""Ground-truth maths over arrays (no I/O): Q0 from P0, first-hit visibility, masks, gt_info, crops."""

from .info import bbox_xywh, crop_xyxy, gt_info, gt_infos, in_image
from .selfocc import Q_AXES, Q_CHANNELS, channel_validity, q0_channels, q0_from_p0
from .visibility import first_hit, instance_masks

__all__ = [
    "Q_AXES", "Q_CHANNELS", "bbox_xywh", "channel_validity", "crop_xyxy", "first_hit", "gt_info",
    "gt_infos", "in_image", "instance_masks", "q0_channels", "q0_from_p0",
]
