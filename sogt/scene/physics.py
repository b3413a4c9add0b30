"""Resting poses: drops that settle in pybullet (convex hulls), or upright placements.

Physics runs in metres; poses come back in millimetres, model frame to world (z up, floor z = 0).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..catalog.mesh import ObjectModel

MM = 1e-3


def drop(
    objects: list[ObjectModel],
    rng: np.random.Generator,
    area: tuple[float, float],
    height: tuple[float, float],
    room_half: float,
    max_seconds: float = 4.0,
    settle_speed: float = 0.005,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], float]:
    """Drop `objects` from random poses above the floor and let them settle.

    area: x/y range of the start positions, height: their z range (mm). Returns the resting
    (R (3, 3), t (3,) mm) of each object and the simulated seconds.
    """
    import pybullet
    from pybullet_utils import bullet_client

    sim = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    try:
        sim.setGravity(0, 0, -9.81)
        dt = 1.0 / 240.0
        sim.setTimeStep(dt)
        floor = sim.createCollisionShape(pybullet.GEOM_PLANE)
        sim.createMultiBody(0, floor)
        half = room_half * MM
        for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
            pos, extent = [0.0, 0.0, 1.0], [half + 0.1, half + 0.1, 1.0]
            pos[axis], extent[axis] = sign * (half + 0.05), 0.05
            wall = sim.createCollisionShape(pybullet.GEOM_BOX, halfExtents=extent)
            sim.createMultiBody(0, wall, basePosition=pos)
        bodies = []
        for obj in objects:
            hull = obj.hull_vertices * MM
            shape = sim.createCollisionShape(pybullet.GEOM_MESH, vertices=hull.tolist())
            quat = Rotation.random(random_state=int(rng.integers(2**31))).as_quat()
            pos = [rng.uniform(*area) * MM, rng.uniform(*area) * MM, rng.uniform(*height) * MM - hull[:, 2].min()]
            body = sim.createMultiBody(baseMass=0.1, baseCollisionShapeIndex=shape, basePosition=pos,
                                       baseOrientation=quat.tolist())
            sim.changeDynamics(body, -1, lateralFriction=0.8, rollingFriction=0.001, spinningFriction=0.001)
            bodies.append(body)
        steps = int(max_seconds / dt)
        done = steps
        for step in range(1, steps + 1):
            sim.stepSimulation()
            if step % 24 == 0 and step > 120:
                speed = max(np.linalg.norm(sim.getBaseVelocity(b)[0]) for b in bodies)
                if speed < settle_speed:
                    done = step
                    break
        poses = []
        for body in bodies:
            pos, quat = sim.getBasePositionAndOrientation(body)
            R = Rotation.from_quat(quat).as_matrix()
            poses.append((R, np.asarray(pos) / MM))
        return poses, done * dt
    finally:
        sim.disconnect()


def upright(
    objects: list[ObjectModel], rng: np.random.Generator, area: tuple[float, float], tries: int = 200
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stand each object on the floor on its model z axis with a random yaw, LM-style,
    at random x/y in `area` (mm) without footprints overlapping where it can be avoided."""
    placed, poses = [], []
    for obj in objects:
        radius = float(np.linalg.norm(obj.vertices[:, :2], axis=1).max())
        for _ in range(tries):
            xy = rng.uniform(*area, size=2)
            if all(np.linalg.norm(xy - q) > radius + r for q, r in placed):
                break
        placed.append((xy, radius))
        R = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
        poses.append((R, np.array([xy[0], xy[1], -obj.vertices[:, 2].min()])))
    return poses
