"""Symmetries of an object's shape, in BOP's models_info form.

A rigid motion S (rotation R about an axis through the surface's centroid c, t = c - R c) is
a symmetry when it moves no point of the surface farther than `tolerance` × diameter from the
surface: the maximum surface deviation that BOP's MSSD measures. A rotation axis is a
continuous symmetry when rotations by several unrelated angles about it all pass.

Candidate axes are the principal axes of the surface and the model frame's axes (BOP's models
are mostly aligned with their symmetry axes); candidate orders 2, 3, 4, 5, 6 and 8; the
discrete set is closed under composition. Shapes only: a texture that breaks a symmetry is not
seen, as in BOP's own models_info for untextured objects.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from ..linalg import matvec

ALGORITHM = 2  # bump when the search changes, so that cached results are redone
DIGITS = 9  # decimals of the numbers written (mm for offsets)
TOLERANCE = 0.01  # of the diameter: BOP's finest MSSD threshold is 0.05 d
ORDERS = (2, 3, 4, 5, 6, 8)
# Fractions of a turn that no finite symmetry group of order <= 8 holds together.
CONTINUOUS_TURNS = (0.0917, 0.2413, 0.3871, 0.5, 0.7129)
N_SAMPLES = 6000  # surface points whose deviation is measured
N_REFERENCE = 40000  # surface points that bound the distance to the surface from above
N_PROBE = 256  # points that reject most candidates before the full measure


class _Surface:
    """Distances from points to a mesh's surface: an upper bound from dense surface samples
    (cheap), made exact by the closest-point query where the bound alone cannot decide."""

    def __init__(self, mesh: trimesh.Trimesh, tolerance_mm: float):
        self.mesh, self.tol = mesh, tolerance_mm
        reference = np.vstack([mesh.vertices, trimesh.sample.sample_surface(mesh, N_REFERENCE, seed=1)[0]])
        self.tree = cKDTree(reference)
        self.points = np.vstack([mesh.vertices, trimesh.sample.sample_surface(mesh, N_SAMPLES, seed=2)[0]])
        self.probe = self.points[np.random.default_rng(3).choice(len(self.points), min(N_PROBE, len(self.points)),
                                                                  replace=False)]

    def _within(self, q: np.ndarray) -> bool:
        bound, _ = self.tree.query(q, distance_upper_bound=np.inf)
        unsure = bound > self.tol
        if not unsure.any():
            return True
        _, exact, _ = trimesh.proximity.closest_point(self.mesh, q[unsure])
        return bool(exact.max() <= self.tol)

    def holds(self, R: np.ndarray, t: np.ndarray) -> bool:
        """Whether R p + t stays within the tolerance of the surface for every sample p, and
        the inverse motion too (so the surface is covered, not just entered)."""
        for points in (self.probe, self.points):  # the probe rejects most candidates cheaply
            if not (self._within(points @ R.T + t) and self._within((points - t) @ R)):
                return False
        return True


def _motion(axis: np.ndarray, angle: float, centre: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The turn by `angle` about `axis` (unit) through `centre`: (R, t = c - R c). Rodrigues'
    formula with libm's cos and sin, which round alike on every CPU (numpy's SIMD ones may not)."""
    x, y, z = (float(a) for a in axis)
    c, s = math.cos(angle), math.sin(angle)
    k = 1.0 - c
    R = np.array([[c + x * x * k, x * y * k - z * s, x * z * k + y * s],
                  [y * x * k + z * s, c + y * y * k, y * z * k - x * s],
                  [z * x * k - y * s, z * y * k + x * s, c + z * z * k]])
    return R, centre - matvec(R, centre)


def _canonical(axis: np.ndarray) -> np.ndarray:
    """A unit axis written the same way on every machine: its largest component positive and
    every component rounded to DIGITS (LAPACK's eigenvectors differ between CPUs in sign and
    in their last bits)."""
    axis = np.asarray(axis, np.float64)
    axis = axis * (1.0 if axis[np.argmax(np.abs(axis))] > 0 else -1.0)
    axis = np.round(axis / math.sqrt(float((axis * axis).sum())), DIGITS) + 0.0
    return axis / math.sqrt(float((axis * axis).sum()))


def _candidate_axes(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    samples = trimesh.sample.sample_surface(mesh, 20000, seed=4)[0]
    _, vectors = np.linalg.eigh(np.cov(samples.T))
    axes: list[np.ndarray] = []
    for a in list(np.eye(3)) + list(vectors.T):
        a = _canonical(a)
        if all(abs(a @ b) < 0.999 for b in axes):
            axes.append(a)
    return axes


def _same(a: tuple, b: tuple, scale: float) -> bool:
    return np.abs(a[0] - b[0]).max() < 1e-6 and np.abs(a[1] - b[1]).max() < 1e-6 * scale


def find_symmetries(vertices: np.ndarray, faces: np.ndarray, diameter: float, tolerance: float = TOLERANCE) -> dict:
    """BOP models_info symmetry fields of a mesh (V, 3) mm, (F, 3): {"symmetries_continuous":
    [{"axis", "offset"}], "symmetries_discrete": [16 numbers, row-major 4x4, mm]}, each key only
    when it has entries. diameter: the object's (mm)."""
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    areas = mesh.area_faces
    centre = (mesh.triangles_center * areas[:, None]).sum(axis=0) / areas.sum()
    surface = _Surface(mesh, tolerance * diameter)
    axes = _candidate_axes(mesh)
    continuous = [a for a in axes if all(surface.holds(*_motion(a, 2 * np.pi * f, centre)) for f in CONTINUOUS_TURNS)]
    if len(continuous) >= 2:
        # Two axes generate every rotation about the centre (a sphere): BOP's format has no
        # word for that, so the model frame's axes are listed.
        continuous = [a for a in np.eye(3) if all(surface.holds(*_motion(a, 2 * np.pi * f, centre))
                                                  for f in CONTINUOUS_TURNS)] or continuous[:3]
        return _fields(continuous, [], centre)
    if continuous:
        # The rest of the group is at most a half turn about an axis across the continuous one
        # (a can that may stand on either lid); all such axes are equivalent, one is listed.
        axis = continuous[0]
        across = [a for a in axes if abs(a @ axis) < 1e-3] + [np.cross(axis, e) for e in np.eye(3)]
        for a in across:
            if np.linalg.norm(a) > 0.5 and surface.holds(*_motion(a / np.linalg.norm(a), np.pi, centre)):
                return _fields(continuous, [_motion(a / np.linalg.norm(a), np.pi, centre)], centre)
        return _fields(continuous, [], centre)
    discrete: list[tuple[np.ndarray, np.ndarray]] = []
    identity = (np.eye(3), np.zeros(3))

    def new(motion) -> bool:
        return not _same(motion, identity, diameter) and not any(_same(motion, d, diameter) for d in discrete)

    for a in axes:
        for order in ORDERS:
            if surface.holds(*_motion(a, 2 * np.pi / order, centre)):
                for k in range(1, order):
                    motion = _motion(a, 2 * np.pi * k / order, centre)
                    if new(motion):
                        discrete.append(motion)
    grew = True
    while grew and len(discrete) < 60:  # close the group: products of symmetries that hold
        grew = False
        for (Ra, ta) in list(discrete):
            for (Rb, tb) in list(discrete):
                product = (Ra @ Rb, Ra @ tb + ta)
                if new(product) and surface.holds(*product):
                    discrete.append(product)
                    grew = True
    return _fields([], discrete, centre)


def _fields(continuous: list, discrete: list, centre: np.ndarray) -> dict:
    """BOP's fields, every number rounded to DIGITS (mm for offsets and translations), so
    that the bytes of models_info.json do not depend on the CPU that found them."""
    def numbers(values) -> list[float]:
        return [float(x) for x in np.round(np.asarray(values, np.float64).ravel(), DIGITS) + 0.0]

    out: dict = {}
    if continuous:
        out["symmetries_continuous"] = [{"axis": numbers(a), "offset": numbers(centre)} for a in continuous]
    if discrete:
        out["symmetries_discrete"] = [numbers(np.vstack([np.c_[R, t], [0, 0, 0, 1]])) for R, t in discrete]
    return out
