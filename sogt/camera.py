"""Pinhole camera maths in BOP/OpenCV conventions (x right, y down, z forward; mm, pixels).

The centre of pixel (u, v) lies at integer coordinates (u, v), so its ray is K⁻¹ [u, v, 1]ᵀ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import SogtError
from .linalg import matmul, matvec


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: intrinsics K (3, 3) in pixels and the image's width and height.
    Equal when K's values and the size are (the generated == would ask an array for a bool)."""

    K: np.ndarray
    width: int
    height: int

    def __eq__(self, other) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (self.width, self.height) == (other.width, other.height) and np.array_equal(self.K, other.K)

    def __hash__(self) -> int:
        return hash((self.width, self.height, np.asarray(self.K, np.float64).tobytes()))


def check_intrinsics(K) -> np.ndarray:
    """Return K as a (3, 3) float64 array, or raise SogtError if it is not a usable camera."""
    K = np.asarray(K, dtype=np.float64)
    if K.size == 9:
        K = K.reshape(3, 3)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise SogtError(f"camera K must be 3x3 and finite, got {np.asarray(K).tolist()}")
    if abs(np.linalg.det(K)) < 1e-9 or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise SogtError(f"camera K is singular or not a pinhole matrix: {K.tolist()}")
    return K


def check_pose(R, t) -> tuple[np.ndarray, np.ndarray]:
    """Return (R (3, 3), t (3,)) float64, or raise SogtError if R is not a rotation."""
    Rs, ts = check_poses(np.asarray(R).reshape(1, 3, 3), np.asarray(t).reshape(1, 3))
    return Rs[0], ts[0]


def check_poses(Rs, ts) -> tuple[np.ndarray, np.ndarray]:
    """Return (Rs (n, 3, 3), ts (n, 3)) float64, or raise SogtError for the first pose whose
    entries are not finite or whose R is not a rotation."""
    Rs = np.asarray(Rs, dtype=np.float64).reshape(-1, 3, 3)
    ts = np.asarray(ts, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(Rs).all(axis=(1, 2)) & np.isfinite(ts).all(axis=1)
    with np.errstate(invalid="ignore"):  # NaN poses are reported below
        err = np.abs(Rs @ Rs.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2), initial=0.0)
        flipped = np.linalg.det(Rs) < 0
    for k in np.flatnonzero(~finite | ~(err <= 1e-4) | flipped)[:1]:
        if not finite[k]:
            raise SogtError("pose has NaN or infinite entries")
        raise SogtError(f"cam_R_m2c is not a rotation matrix: {Rs[k].round(6).tolist()}")
    return Rs, ts


def pixel_rays(K: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame ray directions K⁻¹ [u, v, 1]ᵀ (z = 1) for pixel centres (N,), (N,)."""
    uv1 = np.stack([np.asarray(u, np.float64), np.asarray(v, np.float64), np.ones(np.shape(u))], axis=-1)
    return matvec(np.linalg.inv(K), uv1)


def camera_center_in_model(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 3) camera centre o0 = -Rᵀ t in the model frame (mm), for model-to-camera poses
    R (..., 3, 3), t (..., 3)."""
    return -matvec(np.swapaxes(R, -1, -2), t)


def transform(R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points R p + t, for (N, 3) points."""
    return matvec(R, points) + np.asarray(t)


def compose(R_a: np.ndarray, t_a: np.ndarray, R_b: np.ndarray, t_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of the rigid motion (R_a, t_a) applied after (R_b, t_b): R_a R_b, R_a t_b + t_a."""
    return matmul(R_a, R_b), matvec(R_a, t_b) + np.asarray(t_a)


def project(K: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """(N, 2) pixel coordinates of (N, 3) camera-frame points (z > 0)."""
    p = matvec(K, points_cam)
    return p[:, :2] / p[:, 2:3]
