"""Resting poses: drops that settle in pybullet (convex hulls), or upright placements.

Physics runs in metres; poses come back in millimetres, model frame to world (z up, floor z = 0).
"""

from __future__ import annotations

import os
import pickle

import numpy as np
from scipy.spatial.transform import Rotation

from ..catalog.mesh import ObjectModel
from ..linalg import norm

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

    The simulation runs in a forked child process: pybullet never frees the contact data of
    convex hulls that collided (about 3 MB a drop), and a fresh process per drop also starts
    every drop from the same state, whatever ran before, so the poses are reproducible.
    """
    args = ([o.hull_vertices * MM for o in objects], int(rng.integers(2**63)), area, height,
            room_half, max_seconds, settle_speed)
    if not hasattr(os, "fork"):
        return simulate_drop(*args)
    # os.fork rather than multiprocessing: pool workers are daemons and may not have children.
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: simulate, send the result, leave without cleanup handlers
        try:
            os.close(read_end)
            # pybullet prints its build time at import, across the progress bar; errors come
            # back through the pipe, so the child's own output is not needed.
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            try:
                payload = pickle.dumps((True, simulate_drop(*args)))
            except BaseException as exc:
                payload = pickle.dumps((False, exc))
            with os.fdopen(write_end, "wb") as out:
                out.write(payload)
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as inp:
        payload = inp.read()
    os.waitpid(pid, 0)
    if not payload:
        raise RuntimeError("the physics process died")
    ok, result = pickle.loads(payload)
    if not ok:
        raise result
    return result


def simulate_drop(hulls, seed, area, height, room_half, max_seconds, settle_speed):
    """The drop itself: hulls (list of (H, 3) m) fall from poses drawn from `seed`."""
    import pybullet
    from pybullet_utils import bullet_client

    rng = np.random.default_rng(seed)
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
        for hull in hulls:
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
                speed = max(norm(sim.getBaseVelocity(b)[0]) for b in bodies)
                if speed < settle_speed:
                    done = step
                    break
        poses = []
        for body in bodies:
            pos, quat = sim.getBasePositionAndOrientation(body)
            poses.append((Rotation.from_quat(quat).as_matrix(), np.asarray(pos) / MM))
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
        radius = float(norm(obj.vertices[:, :2]).max())
        for _ in range(tries):
            xy = rng.uniform(*area, size=2)
            if all(norm(xy - q) > radius + r for q, r in placed):
                break
        placed.append((xy, radius))
        R = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_matrix()
        poses.append((R, np.array([xy[0], xy[1], -obj.vertices[:, 2].min()])))
    return poses
