"""Camera poses on a shell around a point of interest, as BOP's recipe samples them."""

from __future__ import annotations

import numpy as np

from ..camera import Camera, project, transform
from ..gt.info import in_image
from ..linalg import matvec, norm
from .layout import SceneLayout


def look_at(position: np.ndarray, target: np.ndarray, inplane: float) -> np.ndarray:
    """(3, 3) camera-to-world rotation of an OpenCV camera (x right, y down, z forward) at
    `position` looking at `target` with world z up, rolled by `inplane` radians."""
    f = target - position
    f = f / norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    if norm(x) < 1e-9:  # looking straight down or up
        x = np.array([1.0, 0.0, 0.0])
    x = x / norm(x)
    y = np.cross(f, x)
    c, s = np.cos(inplane), np.sin(inplane)
    x, y = c * x + s * y, -s * x + c * y
    return np.stack([x, y, f], axis=1)


def sample_cameras(
    layout: SceneLayout,
    objset,
    recipe: dict,
    radius_range: tuple[float, float],
    camera: Camera,
    n: int,
    rng: np.random.Generator,
    max_tries: int = 5000,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """n world-to-camera poses (R_w2c (3, 3), t_w2c (3,) mm).

    Each looks at the target nearest the mean of a random subset of poi_objects targets (as
    BlenderProc's compute_poi; recipe poi = "mean": at the mean itself) from a point on the shell
    (radius_range, recipe elevation, any azimuth), rolled by the recipe's in-plane range; poses
    too close to an object (its bounding sphere) or seeing too few targets are redrawn.
    """
    cfg = recipe["cameras"]
    targets = layout.targets
    centres = np.array([p.t for p in layout.placements])
    radii = np.array([layout.model(objset, p.key).diameter / 2 for p in layout.placements])
    target_centres = np.array([p.t for p in targets])
    min_gap = float(cfg["min_obstacle_distance"])
    need = min(cfg["min_visible_targets"], len(targets))
    k_poi = max(1, min(cfg["poi_objects"], len(targets)))
    poses = []
    for _ in range(max_tries):
        if len(poses) == n:
            break
        drawn = target_centres[rng.choice(len(targets), size=k_poi, replace=False)]
        poi = drawn.mean(axis=0)
        if cfg["poi"] == "nearest":
            poi = drawn[np.argmin(norm(drawn - poi))]
        r = rng.uniform(*radius_range)
        elev = np.radians(rng.uniform(*cfg["elevation"]))
        azim = rng.uniform(0, 2 * np.pi)
        position = poi + r * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
        inplane = np.radians(rng.uniform(*cfg["inplane"]))
        if np.abs(position[:2]).max() > layout.room_half - 100 or not 50 < position[2] < layout.room_height - 100:
            continue
        if (norm(centres - position) - radii < min_gap).any():
            continue
        R_c2w = look_at(position, poi, inplane)
        R_w2c = R_c2w.T
        t_w2c = -matvec(R_w2c, position)
        cam = transform(R_w2c, t_w2c, target_centres)
        front = cam[:, 2] > 0
        uv = project(camera.K, cam[front]) if front.any() else np.zeros((0, 2))
        seen = np.count_nonzero(in_image(uv[:, 0], uv[:, 1], camera.width, camera.height))
        if seen < need:
            continue
        poses.append((R_w2c, t_w2c))
    while len(poses) < n:  # degenerate layouts: repeat the last good view rather than fail
        poses.append(poses[-1] if poses else (np.eye(3), np.array([0.0, 0.0, 1000.0])))
    return poses
