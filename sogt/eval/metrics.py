"""Pose error functions (numpy), as defined by Hinterstoisser et al. (ADD/ADD-S), PoseCNN (AUC)
and the BOP challenge 2019 (VSD, MSSD, MSPD; bop_toolkit's pose_error.py).

R (3, 3) and t (3,) map model to camera, t in mm; pts (N, 3) model points in mm.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..camera import project, transform

# BOP19's thresholds.
BOP_FRACTIONS = np.arange(0.05, 0.51, 0.05)  # VSD τ and θ, MSSD × diameter
MSPD_PX = np.arange(5, 51, 5)  # at an image width of 640
VSD_DELTA_MM = 15.0
AUC_MAX_MM = 100.0  # PoseCNN's curve, 0 to 10 cm
# The median angle of a uniformly random rotation, the chance level of a rotation error: the
# angle's CDF is (θ - sin θ) / π, which is 1/2 at θ = 2.30988 rad.
RANDOM_ROTATION_MEDIAN_DEG = 132.346


def add(R_e, t_e, R_g, t_g, pts) -> float:
    """ADD: mean distance (mm) of corresponding model points."""
    return float(np.linalg.norm(transform(R_e, t_e, pts) - transform(R_g, t_g, pts), axis=1).mean())


def adi(R_e, t_e, R_g, t_g, pts) -> float:
    """ADD-S (ADI): mean distance (mm) from each GT-posed point to the nearest estimated one."""
    est = transform(R_e, t_e, pts)
    return float(cKDTree(est).query(transform(R_g, t_g, pts), k=1)[0].mean())


def rotation_error_deg(R_e, R_g) -> float:
    """Angle (degrees) of R_e R_gᵀ."""
    cos = (np.trace(np.asarray(R_e) @ np.asarray(R_g).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def translation_error_mm(t_e, t_g) -> float:
    return float(np.linalg.norm(np.asarray(t_e, float).ravel() - np.asarray(t_g, float).ravel()))


def is_symmetric(info: dict) -> bool:
    """Whether a models_info entry lists symmetries: ADD-S, not ADD, then scores the object."""
    return bool(info.get("symmetries_discrete")) or bool(info.get("symmetries_continuous"))


def symmetry_transformations(info: dict, max_step: float = 0.01) -> list[tuple[np.ndarray, np.ndarray]]:
    """(R, t) symmetry transformations of an object from its models_info entry: the identity,
    the discrete ones, and the continuous ones sampled so that no point of the object moves by
    more than `max_step` × diameter between samples (bop_toolkit's get_symmetry_transformations)."""
    discrete = [(np.eye(3), np.zeros(3))]
    for m in info.get("symmetries_discrete", []):
        m = np.asarray(m, float).reshape(4, 4)
        discrete.append((m[:3, :3], m[:3, 3]))
    continuous = [(np.eye(3), np.zeros(3))]
    for sym in info.get("symmetries_continuous", []):
        axis = np.asarray(sym["axis"], float)
        axis = axis / np.linalg.norm(axis)
        offset = np.asarray(sym.get("offset", [0, 0, 0]), float)
        steps = int(np.ceil(np.pi / max_step))
        for R in Rotation.from_rotvec(np.outer(2.0 * np.pi * np.arange(1, steps) / steps, axis)).as_matrix():
            continuous.append((R, offset - R @ offset))
    return [(Rc @ Rd, Rc @ td + tc) for Rd, td in discrete for Rc, tc in continuous]


# Points x symmetries x 3 values held at once by MSSD/MSPD (8 bytes each).
CHUNK = 1 << 21


def _symmetric_poses(R_g, t_g, syms) -> tuple[np.ndarray, np.ndarray]:
    """(S, 3, 3), (S, 3): the GT pose composed with each symmetry, R_g S_R and R_g S_t + t_g."""
    Rs = np.array([R for R, _ in syms], np.float64)
    ts = np.array([t for _, t in syms], np.float64)
    R_g, t_g = np.asarray(R_g, np.float64), np.asarray(t_g, np.float64).ravel()
    return np.einsum("ij,sjk->sik", R_g, Rs), np.einsum("ij,sj->si", R_g, ts) + t_g


def _worst_per_pose(pts: np.ndarray, A: np.ndarray, b: np.ndarray, distance, probe: int = 256) -> float:
    """min over poses s of max over points p of distance(X, Y, Z, rows), where X, Y, Z (n, s)
    are the coordinates of A_s p + b_s of the points `rows` for a chunk of poses.

    Exact, and pruned: the max over a probe of the points bounds each pose's max from below,
    so poses whose bound is not under the best full max so far are never measured in full.
    """
    pts = np.ascontiguousarray(pts, np.float64)

    def worst(rows, poses):
        xyz = [pts[rows] @ A[poses, c, :].T + b[poses, c] for c in range(3)]
        return distance(*xyz, rows).max(axis=0)

    probe_rows = np.arange(0, len(pts), max(1, len(pts) // probe))
    bound = worst(probe_rows, slice(None))
    best = np.inf
    step = max(1, CHUNK // (3 * max(len(pts), 1)))
    order = np.argsort(bound, kind="stable")
    for a in range(0, len(order), step):
        poses = order[a:a + step]
        poses = poses[bound[poses] < best]
        if not len(poses):
            break  # sorted: every later bound is at least as large
        best = min(best, float(worst(slice(None), poses).min()))
    return best


def mssd(R_e, t_e, R_g, t_g, pts, syms) -> float:
    """MSSD: min over symmetries S of the max distance (mm) between R_e p + t_e and the
    GT pose applied to S p, over all of `pts` (bop_toolkit uses every model vertex).

    |D p + c|² with D = R_e - R_g S_R and c = t_e - (R_g S_t + t_g) is a quadratic in p, so the
    squared distances of all points under all symmetries are one matrix product of the
    points' monomials (N, 10) with each symmetry's coefficients (10, S). Its rounding error
    is about 1e-16 × |c|², far below any MSSD threshold (0.05 diameters and up).
    """
    pts = np.asarray(pts, np.float64)
    A, b = _symmetric_poses(R_g, t_g, syms)
    D = np.asarray(R_e, np.float64)[None] - A
    c = np.asarray(t_e, np.float64).ravel()[None] - b
    M = np.einsum("sji,sjk->sik", D, D)
    w = 2.0 * np.einsum("sji,sj->si", D, c)
    coef = np.column_stack([M[:, 0, 0], M[:, 1, 1], M[:, 2, 2], 2 * M[:, 0, 1], 2 * M[:, 0, 2], 2 * M[:, 1, 2],
                            w, (c * c).sum(axis=1)])
    x, y, z = pts.T
    monomials = np.column_stack([x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, np.ones(len(pts))])
    step = max(1, CHUNK // max(len(pts), 1))
    worst = min(float((monomials @ coef[a:a + step].T).max(axis=0).min()) for a in range(0, len(coef), step))
    return float(np.sqrt(max(worst, 0.0)))


def mspd(R_e, t_e, R_g, t_g, K, pts, syms) -> float:
    """MSPD: min over symmetries of the max 2D distance (pixels) between projections, over
    all of `pts`."""
    K = np.asarray(K, np.float64)
    est = project(K, transform(R_e, t_e, pts))
    A, b = _symmetric_poses(R_g, t_g, syms)

    def distance(u, v, w, rows):  # homogeneous pixel coordinates: K is folded into the poses
        u /= w
        v /= w
        u -= est[rows, 0:1]
        v -= est[rows, 1:2]
        return np.sqrt(u * u + v * v)

    return _worst_per_pose(pts, np.einsum("ij,sjk->sik", K, A), np.einsum("ij,sj->si", K, b), distance)


@functools.lru_cache(maxsize=8)
def _pixel_slopes(K_bytes: bytes, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """x (1, W) = (u - cx) / fx and y (H, 1) = (v - cy) / fy at integer pixel coordinates."""
    K = np.frombuffer(K_bytes).reshape(3, 3)
    return ((np.arange(w) - K[0, 2]) / K[0, 0])[None, :], ((np.arange(h) - K[1, 2]) / K[1, 1])[:, None]


def distance_image(depth: np.ndarray, K: np.ndarray, box=(slice(None), slice(None))) -> np.ndarray:
    """(H, W) depth (Z, mm) -> distance from the camera centre (mm), 0 stays 0; box: the part
    to compute. Summed as bop_toolkit's depth_im_to_dist_im_fast sums, in float64."""
    x, y = _pixel_slopes(np.ascontiguousarray(K, np.float64).tobytes(), *depth.shape)
    d = depth[box].astype(np.float64)
    return np.sqrt((x[:, box[1]] * d) ** 2 + (y[box[0]] * d) ** 2 + d ** 2)


def _visible(d_test, d_model, delta):
    # BOP19: a model pixel is visible where it is not behind the test surface by more than
    # delta, or where the test depth is missing. In float32, as bop_toolkit subtracts.
    diff = d_model.astype(np.float32) - d_test.astype(np.float32)
    return ((diff <= delta) | (d_test == 0)) & (d_model > 0)


def vsd(depth_est, depth_gt, depth_test, K, diameter, taus=BOP_FRACTIONS, delta=VSD_DELTA_MM) -> np.ndarray:
    """VSD errors (one per τ, τ relative to the diameter) from the depth renders (mm) of the
    model at the estimated and GT poses and the test image's depth (mm), BOP19 variant with
    the step cost. Depths become distances along the rays of integer pixel coordinates, as
    bop_toolkit's depth_im_to_dist_im_fast does, whatever the renders' pixel centres."""
    rows, cols = np.nonzero((depth_est > 0) | (depth_gt > 0))
    if len(rows) == 0:
        return np.ones(len(taus))
    # Only pixels that either render covers can be visible: work on their bounding box.
    box = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
    d_test, d_gt, d_est = (distance_image(d, K, box) for d in (depth_test, depth_gt, depth_est))
    vis_gt = _visible(d_test, d_gt, delta)
    vis_est = _visible(d_test, d_est, delta) | (vis_gt & (d_est > 0))
    union = vis_gt | vis_est
    inter = vis_gt & vis_est
    n_union = np.count_nonzero(union)
    if n_union == 0:
        return np.ones(len(taus))
    dist = np.abs(d_gt[inter] - d_est[inter]) / diameter
    n_comp = n_union - np.count_nonzero(inter)
    return np.array([(np.count_nonzero(dist >= tau) + n_comp) / n_union for tau in taus])


def auc(errors_mm, max_mm: float = AUC_MAX_MM, n: int = 1000) -> float:
    """Area under the accuracy-threshold curve for thresholds 0..max_mm, normalised to [0, 1]
    (PoseCNN's AUC of ADD/ADD-S; unmatched instances count as infinite errors)."""
    e = np.sort(np.asarray(errors_mm, float))
    if len(e) == 0:
        return 0.0
    ths = np.linspace(0.0, max_mm, n)
    acc = np.searchsorted(e, ths, side="right") / len(e)
    return float(np.trapezoid(acc, ths) / max_mm)
