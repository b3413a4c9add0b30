"""The SO-Pose network (paper §3, §4.1): a ResNet encoder, a geometry decoder (visible mask,
xyz, surface regions), a self-occlusion decoder (Q0, 6 channels) and Patch-PnP, which reads
both layers and regresses the allocentric rot6d and SITE translation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec

import torch
import torch.nn as nn
import torchvision

from ..errors import SogtError
from .site import SITE_RES

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
BACKBONES = {"resnet18": 512, "resnet34": 512, "resnet50": 2048}


@dataclass(frozen=True)
class NetConfig:
    """backbone: a torchvision ResNet; in_res: input side (out_res = in_res / 4);
    width: decoder channels; use_q: the self-occlusion layer (False: GDR-Net-style baseline);
    dense_head: what the xyz and Q outputs pass through, "linear" (SO-Pose's) or "sigmoid"
    (sogt's first choice, so what a checkpoint without the field was trained with);
    site_res: the res of SITE's δz (site.py; SO-Pose's is out_res)."""

    # Declared with their ranges: a checkpoint's net_config is read back through them.
    n_objects: Annotated[int, msgspec.Meta(ge=1, le=1 << 20)]
    backbone: Literal["resnet18", "resnet34", "resnet50"] = "resnet34"
    in_res: Annotated[int, msgspec.Meta(ge=32, le=2048, multiple_of=32)] = 256
    width: Annotated[int, msgspec.Meta(ge=1, le=4096)] = 256
    n_regions: Annotated[int, msgspec.Meta(ge=1, le=4096)] = 64
    use_q: bool = True
    dense_head: Literal["sigmoid", "linear"] = "sigmoid"
    site_res: Annotated[int, msgspec.Meta(ge=1, le=4096)] = SITE_RES

    @property
    def out_res(self) -> int:
        return self.in_res // 4


# New runs' heads are linear, as SO-Pose's (level with sigmoid on the duck set: docs/training.md);
# NetConfig's default stays sigmoid, what checkpoints that predate the field were trained with.
PRESETS = {
    "full": {"backbone": "resnet34", "in_res": 256, "width": 256, "dense_head": "linear"},
    "cpu-mini": {"backbone": "resnet18", "in_res": 96, "width": 32, "n_regions": 16, "dense_head": "linear"},
}


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(32, channels // 4), channels)


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), _norm(cout), nn.GELU())


class Decoder(nn.Sequential):
    """Stride-32 features -> stride-4 maps: one transposed conv and two bilinear upsamplings
    (CDPN's head), each followed by two 3x3 convs, then a 1x1 output layer."""

    def __init__(self, cin: int, width: int, cout: int):
        layers = [nn.ConvTranspose2d(cin, width, 4, 2, 1, bias=False), _norm(width), nn.GELU(),
                  _conv(width, width), _conv(width, width)]
        for _ in range(2):
            layers += [nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                       _conv(width, width), _conv(width, width)]
        out = nn.Conv2d(width, cout, 1)
        nn.init.normal_(out.weight, std=0.01)
        nn.init.zeros_(out.bias)
        super().__init__(*layers, out)


class PatchPnP(nn.Module):
    """Dense 2D-3D(-Q) maps (B, C, S, S) -> rot6d (B, 6) and SITE (B, 3)."""

    def __init__(self, cin: int, out_res: int, width: int = 128):
        super().__init__()
        self.convs = nn.Sequential(_conv(cin, width, 2), _conv(width, width, 2), _conv(width, width, 2))
        side = out_res // 8
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(width * side * side, 1024), nn.LeakyReLU(0.1),
                                nn.Linear(1024, 256), nn.LeakyReLU(0.1))
        self.rot = nn.Linear(256, 6)
        self.trans = nn.Linear(256, 3)
        nn.init.normal_(self.rot.weight, std=0.01)
        nn.init.normal_(self.trans.weight, std=0.01)
        with torch.no_grad():  # start from the identity rotation and a centred object
            self.rot.bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]))
            self.trans.bias.copy_(torch.tensor([0.0, 0.0, 1.0]))

    def forward(self, x):
        h = self.fc(self.convs(x))
        return self.rot(h), self.trans(h)


# Where checkpoints keep the weights (torchvision's files are the state_dict itself), and the
# prefixes that wrappers (DataParallel, detectron2, mmcv, timm-style models) put before keys.
STATE_KEYS = ("state_dict", "model", "model_state_dict", "net")
KEY_PREFIXES = ("module.", "backbone.body.", "backbone.", "encoder.", "model.", "resnet.", "body.")


def backbone_state(state: dict, wanted: dict, source: str) -> dict:
    """The tensors of `state` (a loaded checkpoint) renamed to the keys of `wanted` (a ResNet's
    state_dict without its classifier and BatchNorm counters): unwrapped from STATE_KEYS, with
    the KEY_PREFIXES that make every wanted key present stripped. SogtError naming the missing,
    unexpected or misshapen keys otherwise; `fc.*` and the counters may be present or not."""
    for key in STATE_KEYS:
        if isinstance(state.get(key), dict):
            state = state[key]
            break
    state = {k: v for k, v in state.items() if isinstance(k, str) and torch.is_tensor(v)}
    renamed = state
    for prefix in ("",) + KEY_PREFIXES:
        candidate = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
        if set(wanted) <= set(candidate):
            renamed = candidate
            break
    missing = sorted(set(wanted) - set(renamed))
    unexpected = sorted(k for k in set(renamed) - set(wanted)
                        if not (k.startswith("fc.") or k.endswith("num_batches_tracked")))
    if missing or unexpected:
        def few(keys):
            return ", ".join(keys[:4]) + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")
        found = [f"{len(missing)} missing ({few(missing)})"] if missing else []
        found += [f"{len(unexpected)} unexpected ({few(unexpected)})"] if unexpected else []
        raise SogtError(f"backbone weights {source} do not fit the network: {'; '.join(found)} keys")
    misshapen = [k for k, v in wanted.items() if renamed[k].shape != v.shape]
    if misshapen:
        k = misshapen[0]
        raise SogtError(f"backbone weights {source}: {k} is {tuple(renamed[k].shape)}, the network's is "
                        f"{tuple(wanted[k].shape)} (another backbone?)")
    return {k: renamed[k] for k in wanted}


def load_backbone(resnet: nn.Module, path: str) -> None:
    """Load a local ImageNet checkpoint into a torchvision ResNet, strictly (backbone_state),
    with torch's weights_only unpickler."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:
        raise SogtError(f"cannot read backbone weights {path} (only tensors and plain data are loaded)") from None
    if not isinstance(state, dict):
        raise SogtError(f"{path} is not a state_dict")
    # torchvision's ImageNet files predate BatchNorm's num_batches_tracked counters.
    wanted = {k: v for k, v in resnet.state_dict().items()
              if not (k.startswith("fc.") or k.endswith("num_batches_tracked"))}
    resnet.load_state_dict(backbone_state(state, wanted, path), strict=False)


class SOPoseNet(nn.Module):
    """forward(rgb (B, 3, in, in) uint8 or float in [0, 1], obj_index (B,), coord (B, 2, out, out)) -> dict:
    mask (B, out, out) logits, xyz (B, 3, out, out) in [0, 1] box units, region (B, R+1, out, out)
    logits, q (B, 6, out, out) in [0, 1] box units (absent without use_q), rot6d (B, 6) allocentric,
    site (B, 3). Heads are per object (class-aware); the object's own channels are picked."""

    def __init__(self, cfg: NetConfig, backbone_weights: str | None = None):
        super().__init__()
        self.cfg = cfg
        if cfg.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {cfg.backbone} (choose from {', '.join(BACKBONES)})")
        resnet = getattr(torchvision.models, cfg.backbone)(weights=None)
        if backbone_weights:
            load_backbone(resnet, backbone_weights)
        self.encoder = nn.Sequential(*list(resnet.children())[:-2])
        feat = BACKBONES[cfg.backbone]
        n, r = cfg.n_objects, cfg.n_regions + 1
        self.geo_channels = (1, 3, r)
        self.geometry = Decoder(feat, cfg.width, n * sum(self.geo_channels))
        self.selfocc = Decoder(feat, cfg.width, n * 6) if cfg.use_q else None
        pnp_in = 3 + cfg.n_regions + 2 + (6 if cfg.use_q else 0)  # xyz, region probabilities, 2D coords, Q0
        self.pnp = PatchPnP(pnp_in, cfg.out_res)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))

    @staticmethod
    def _pick(maps: torch.Tensor, obj_index: torch.Tensor, channels: int) -> torch.Tensor:
        b, _, h, w = maps.shape
        maps = maps.view(b, -1, channels, h, w)
        return maps[torch.arange(b, device=maps.device), obj_index]

    def forward(self, rgb: torch.Tensor, obj_index: torch.Tensor, coord: torch.Tensor) -> dict:
        if rgb.dtype == torch.uint8:
            rgb = rgb.float() / 255.0
        feats = self.encoder((rgb - self.mean) / self.std)
        geo = self._pick(self.geometry(feats), obj_index, sum(self.geo_channels))
        mask, xyz, region = torch.split(geo, self.geo_channels, dim=1)
        squash = torch.sigmoid if self.cfg.dense_head == "sigmoid" else (lambda x: x)
        out = {"mask": mask[:, 0], "xyz": squash(xyz), "region": region}
        parts = [out["xyz"], torch.softmax(region, dim=1)[:, 1:], coord]
        if self.selfocc is not None:
            out["q"] = squash(self._pick(self.selfocc(feats), obj_index, 6))
            parts.insert(1, out["q"])
        out["rot6d"], out["site"] = self.pnp(torch.cat(parts, dim=1))
        return out
