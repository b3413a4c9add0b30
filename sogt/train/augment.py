"""Training-time augmentation: background replacement, colour jitter, channel inversion and
coarse dropout of the input crops, and erosion of the loss mask (GDR-Net's and SO-Pose's).

Both are split in two. The data workers only draw each sample's parameters (a few numbers
from the caller's numpy Generator, so a sample is the same whichever worker makes it);
`augment_batch` then applies them to the whole batch on the training device. Pixel work in
the workers is what starves a GPU: done per crop with Pillow and scipy it cost about 1.6 ms
of each sample's ~7 ms there, while on the batch it is one matrix product, one grouped
convolution, a little noise and a few shifted ANDs.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

COLOR_PROB = 0.8  # GDR-Net applies its colour augmentation to 80% of the crops
LUMA = (0.299, 0.587, 0.114)
# brightness, contrast, saturation, hue (turns), blur sigma (px, 0: none), noise amplitude (0:
# none), coarse dropout (0/1), invert red, green, blue (0/1)
IDENTITY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], np.float32)
BLUR_RADIUS = 3  # taps on each side; enough for the largest sigma drawn (1 px)
# GDR-Net's imgaug terms: Sometimes(0.3, Invert(0.2, per_channel=True)) and
# Sometimes(0.5, CoarseDropout(p=0.2, size_percent=0.05)).
INVERT_PROB, INVERT_CHANNEL_PROB = 0.3, 0.2
DROPOUT_PROB, DROPOUT_FRACTION, DROPOUT_CELLS = 0.5, 0.2, 0.05
# GDR-Net's CHANGE_BG_PROB: half of the crops get a new background outside the instance's
# visible mask, here one of BACKGROUNDS tileable procedural textures (no VOC download), rolled.
# GDR-Net replaces and drops out on the whole image before its zoom-in; sogt does both on the
# crop, so its dropout cells are 5% of the crop, not of the image.
BACKGROUND_PROB, BACKGROUNDS = 0.5, 32


def draw_color(rng: np.random.Generator, strength: float = 1.0) -> tuple[np.ndarray, np.int64]:
    """One crop's colour parameters: ((10,) float32 as in IDENTITY, noise seed). strength
    (0..1) scales the probability of each change: with 1 - COLOR_PROB x strength the crop is
    left as it is."""
    if rng.random() >= COLOR_PROB * strength:
        return IDENTITY.copy(), np.int64(0)
    params = [rng.uniform(0.6, 1.4), rng.uniform(0.6, 1.4), rng.uniform(0.5, 1.5), rng.uniform(-0.05, 0.05)]
    params.append(rng.uniform(0.3, 1.0) if rng.random() < 0.2 else 0.0)
    params.append(float(rng.integers(2, 9)) if rng.random() < 0.3 else 0.0)
    seed = np.int64(rng.integers(1, 2**62))
    params.append(float(rng.random() < DROPOUT_PROB * strength))
    inverted = rng.random(3) < INVERT_CHANNEL_PROB if rng.random() < INVERT_PROB * strength else np.zeros(3, bool)
    params += [float(x) for x in inverted]
    return np.array(params, np.float32), seed


def dropout_cells(in_res: int) -> int:
    """Cells per side of the coarse dropout grid: 5% of the crop's side, at least 1."""
    return max(1, math.ceil(DROPOUT_CELLS * in_res))


def draw_dropout(rng: np.random.Generator | None, params: np.ndarray, in_res: int) -> np.ndarray:
    """(cells, cells) bool: the grid cells coarse dropout blacks out (none unless params[6])."""
    cells = dropout_cells(in_res)
    if rng is None or params[6] < 0.5:
        return np.zeros((cells, cells), bool)
    return rng.random((cells, cells)) < DROPOUT_FRACTION


def draw_background(rng: np.random.Generator | None, in_res: int, strength: float = 1.0) -> np.ndarray:
    """(3,) int64: a background's index (-1: keep the crop's) and its roll (rows, columns);
    a new one with probability BACKGROUND_PROB x strength."""
    if rng is None or rng.random() >= BACKGROUND_PROB * strength:
        return np.array([-1, 0, 0], np.int64)
    return np.array([rng.integers(BACKGROUNDS), *rng.integers(0, in_res, 2)], np.int64)


_BANKS: dict = {}


def background_bank(in_res: int, device) -> torch.Tensor:
    """(BACKGROUNDS, 3, in_res, in_res) uint8: the colour maps of seeded procedural room
    materials (the same on every process), made once per size and device."""
    key = (in_res, str(device))
    if key not in _BANKS:
        from ..scene.procedural import procedural_material

        maps = [procedural_material(np.random.default_rng([0x6267, k])).color for k in range(BACKGROUNDS)]
        bank = torch.as_tensor(np.stack(maps)).permute(0, 3, 1, 2)
        bank = F.interpolate(bank, size=(in_res, in_res), mode="bilinear", antialias=True, align_corners=False)
        _BANKS[key] = (bank.clamp(0, 1) * 255 + 0.5).to(torch.uint8).to(device)
    return _BANKS[key]


def replace_background(rgb: torch.Tensor, crop_mask: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """rgb (B, 3, S, S) uint8 with the pixels outside crop_mask (B, S, S) taken from the
    drawn background (B, 3) of `draw_background`, where its index is not -1: bank texture
    `index` rolled by (rows, columns), as torch.roll would."""
    background = background.to(rgb.device)
    chosen = background[:, 0] >= 0
    if not bool(chosen.any()):
        return rgb
    size = rgb.shape[-1]
    bank = background_bank(size, rgb.device)
    pixels = torch.arange(size, device=rgb.device)
    rows = (pixels[None] - background[:, 1, None]) % size  # (B, S)
    cols = (pixels[None] - background[:, 2, None]) % size
    picked = bank[background[:, 0].clamp_min(0)]  # (B, 3, S, S)
    batch = torch.arange(len(rgb), device=rgb.device)[:, None, None]
    rolled = picked.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2)
    keep = crop_mask.to(rgb.device).bool() | ~chosen[:, None, None]
    return torch.where(keep[:, None], rgb, rolled)


def color_matrices(params: torch.Tensor, mean_luma: torch.Tensor) -> torch.Tensor:
    """(B, 3, 4) RGB affine maps from (B, >= 4) parameters and (B,) mean luma of each crop:
    saturation (blend with luma), hue (rotation about the grey axis), contrast (blend with the
    mean luma), then brightness (scale)."""
    b, c, s, h = params[:, 0], params[:, 1], params[:, 2], params[:, 3]
    eye = torch.eye(3, dtype=params.dtype, device=params.device)
    grey = torch.tensor(LUMA, dtype=params.dtype, device=params.device).expand(3, 3)
    sat = s[:, None, None] * eye + (1.0 - s)[:, None, None] * grey
    # Rodrigues' rotation by 2π h about k = (1, 1, 1)/√3.
    theta = 2.0 * math.pi * h
    k = torch.full((3,), 1.0 / math.sqrt(3.0), dtype=params.dtype, device=params.device)
    kx = torch.tensor([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]],
                      dtype=params.dtype, device=params.device) / math.sqrt(3.0)
    rot = (torch.cos(theta)[:, None, None] * eye + torch.sin(theta)[:, None, None] * kx
           + (1.0 - torch.cos(theta))[:, None, None] * torch.outer(k, k))
    lin = (b * c)[:, None, None] * rot @ sat
    offset = (b * (1.0 - c) * mean_luma)[:, None].expand(-1, 3)
    return torch.cat([lin, offset[..., None]], dim=2)


def gaussian_taps(sigma: torch.Tensor, radius: int = BLUR_RADIUS) -> torch.Tensor:
    """(B, 2 radius + 1) normalised 1D Gaussian taps; sigma 0 gives the identity tap."""
    x = torch.arange(-radius, radius + 1, dtype=sigma.dtype, device=sigma.device)
    safe = sigma.clamp_min(1e-6)[:, None]
    taps = torch.exp(-0.5 * (x / safe) ** 2)
    taps = torch.where(sigma[:, None] > 0, taps, (x == 0).to(sigma.dtype).expand_as(taps))
    return taps / taps.sum(dim=1, keepdim=True)


def color_augment(rgb: torch.Tensor, params: torch.Tensor, noise_seed: torch.Tensor,
                  dropout: torch.Tensor | None = None) -> torch.Tensor:
    """Apply drawn colour parameters to a batch.

    rgb (B, 3, H, W) uint8; params (B, 10) from `draw_color`; noise_seed (B,) int64;
    dropout (B, cells, cells) bool from `draw_dropout`, or None.
    Returns (B, 3, H, W) float32 in [0, 1]: channel inversion, colour matrix, clamp, blur,
    integer noise, clamp, coarse dropout (imgaug draws an order per image; this one is fixed).
    The noise of each crop comes from its own seed, so a batch is the same on any device
    count or worker split.
    """
    x = rgb.float()
    params = params.to(x.device, torch.float32)
    inverted = params[:, 7:10, None, None] > 0.5
    x = torch.where(inverted, 255.0 - x, x)
    luma = torch.tensor(LUMA, device=x.device)
    mean_luma = torch.einsum("bchw,c->b", x, luma) / (x.shape[2] * x.shape[3])
    m = color_matrices(params, mean_luma)
    x = (torch.einsum("bij,bjhw->bihw", m[:, :, :3], x) + m[:, :, 3, None, None]).clamp(0.0, 255.0)
    blurred = torch.nonzero(params[:, 4] > 0).flatten()
    if len(blurred):
        taps = gaussian_taps(params[blurred, 4]).repeat_interleave(3, dim=0)  # one per channel
        n, size = taps.shape
        flat = x[blurred].reshape(1, n, *x.shape[2:])
        r = BLUR_RADIUS
        flat = F.conv2d(F.pad(flat, (r, r, 0, 0), mode="replicate"), taps.view(n, 1, 1, size), groups=n)
        flat = F.conv2d(F.pad(flat, (0, 0, r, r), mode="replicate"), taps.view(n, 1, size, 1), groups=n)
        x[blurred] = flat.reshape(len(blurred), *x.shape[1:])
    amp = params[:, 5]
    for i in torch.nonzero(amp > 0).flatten().tolist():
        gen = torch.Generator(device=x.device).manual_seed(int(noise_seed[i]))
        a = int(amp[i])
        x[i] += torch.randint(-a, a + 1, x.shape[1:], generator=gen, device=x.device, dtype=torch.int16)
    x.clamp_(0.0, 255.0)
    if dropout is not None:
        cells = F.interpolate(dropout.to(x.device)[:, None].float(), size=x.shape[-2:], mode="nearest")
        x = x * (1.0 - cells)
    return x / 255.0


def draw_erosion(rng: np.random.Generator, max_px: int = 1, prob: float = 0.5) -> np.int64:
    """How many pixels (0..max_px) `erode_masks` takes off one sample's loss mask."""
    if max_px <= 0 or rng.random() >= prob:
        return np.int64(0)
    return np.int64(rng.integers(1, max_px + 1))


def erode_masks(masks: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """(B, H, W) masks, each eroded by its own (B,) number of pixels (4-neighbourhood, outside
    counts as empty; the same as scipy.ndimage.binary_erosion).

    It erodes the mask that weights the xyz, region and Q losses: the pixels at a silhouette
    are the least reliable, in real data and in the network's low-resolution outputs alike.
    """
    out = masks > 0.5
    for step in range(int(pixels.max()) if len(pixels) else 0):
        p = F.pad(out, (1, 1, 1, 1))
        shrunk = out & p[:, :-2, 1:-1] & p[:, 2:, 1:-1] & p[:, 1:-1, :-2] & p[:, 1:-1, 2:]
        out = torch.where((pixels.to(out.device) > step)[:, None, None], shrunk, out)
    return out.to(masks.dtype)


def augment_batch(batch: dict) -> dict:
    """Apply the background, colour and loss-mask augmentation the workers drew to a collated
    batch (on its device); the other entries are untouched."""
    rgb = replace_background(batch["rgb"], batch["crop_mask"], batch["background"])
    batch["rgb"] = color_augment(rgb, batch["color"], batch["noise_seed"], batch["dropout"])
    batch["loss_mask"] = erode_masks(batch["loss_mask"], batch["erode"])
    return batch
