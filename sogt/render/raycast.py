"""The exact GT ray-cast pass: every instance cast alone, all in one Mitsuba call per frame.

Each object sits once in an 'atlas' scene, at its own grid cell far enough from the others
that their bounding spheres are disjoint. A ray meant for an instance is expressed in that
object's model frame and clipped to its bounding sphere, so it can only ever meet that
object. The frame's first-hit map is then the nearest of these per-instance hits
(`sogt.gt.first_hit`), which equals casting against all instances together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import check_intrinsics, check_pose, pixel_rays
from ..catalog.mesh import ObjectModel
from .variant import set_variant


@dataclass
class FrameHits:
    """Amodal hits of every instance of a frame, sorted by instance.

    inst (N,) int32 instance index; u, v (N,) int32 pixel (may lie outside the image when a
    canvas margin is used); p0 (N, 3) float64 model-frame surface point, mm; z (N,) float64
    camera-frame depth, mm. offsets (n + 1,): instance k owns rows offsets[k]:offsets[k+1].
    """

    inst: np.ndarray
    u: np.ndarray
    v: np.ndarray
    p0: np.ndarray
    z: np.ndarray
    offsets: np.ndarray

    def of(self, k: int) -> slice:
        return slice(int(self.offsets[k]), int(self.offsets[k + 1]))


class RayCaster:
    """A Mitsuba scene holding each object once, for exact first-hit ray casts.

    objects: obj_id -> ObjectModel (mm). variant: a Mitsuba variant or None for automatic.
    """

    def __init__(self, objects: dict[int, ObjectModel], variant: str | None = None):
        self.variant = set_variant(variant)
        import mitsuba as mi

        self._mi = mi
        self.obj_ids = sorted(objects)
        self.objects = {i: objects[i] for i in self.obj_ids}
        self.center, self.radius, self.offset = {}, {}, {}
        for i, obj in self.objects.items():
            lo, hi = obj.vertices.min(axis=0), obj.vertices.max(axis=0)
            c = (lo + hi) / 2.0
            self.center[i] = c
            # A little slack so that grazing rays are not clipped away.
            self.radius[i] = float(np.linalg.norm(obj.vertices - c, axis=1).max()) * 1.001 + 1e-3
        cell = 2.5 * max(self.radius.values())
        side = int(np.ceil(len(self.obj_ids) ** (1 / 3)))
        shapes = {"type": "scene"}
        for n, i in enumerate(self.obj_ids):
            grid = np.array([n % side, (n // side) % side, n // (side * side)], float)
            self.offset[i] = grid * cell - self.center[i]
            shapes[f"obj_{i}"] = self._mesh(i)
        self.scene = mi.load_dict(shapes)

    def box(self, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(box_min (3,), box_max (3,)) of the object's cuboid Ω, mm."""
        obj = self.objects[obj_id]
        return obj.box_min, obj.box_max

    def _mesh(self, obj_id: int):
        mi = self._mi
        obj = self.objects[obj_id]
        vertices = (obj.vertices + self.offset[obj_id]).astype(np.float32)
        mesh = mi.Mesh(
            f"obj_{obj_id}", vertex_count=len(vertices), face_count=len(obj.faces),
            has_vertex_normals=False, has_vertex_texcoords=False,
        )
        params = mi.traverse(mesh)
        params["vertex_positions"] = mi.Float(vertices.ravel())
        params["faces"] = mi.UInt(obj.faces.astype(np.uint32).ravel())
        params.update()
        return mesh

    def cast(
        self, obj_ids: np.ndarray, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit of each ray against its own object alone.

        obj_ids: (N,) object of each ray; origins: (N, 3) model frame, mm; directions: (N, 3)
        model frame, any length. Returns hit (N,) bool, t (N,) distance along the unit
        direction, mm, and p0 (N, 3) float64 model-frame hit points (0 where no hit).
        """
        n = len(obj_ids)
        hit = np.zeros(n, bool)
        t_hit = np.zeros(n)
        p0 = np.zeros((n, 3))
        if n == 0:
            return hit, t_hit, p0
        d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        centers = np.array([self.center[i] for i in self.obj_ids])
        radii = np.array([self.radius[i] for i in self.obj_ids])
        offsets = np.array([self.offset[i] for i in self.obj_ids])
        slot = np.searchsorted(self.obj_ids, obj_ids)
        oc = origins - centers[slot]
        b = np.einsum("ij,ij->i", d, oc)
        disc = b * b - (np.einsum("ij,ij->i", oc, oc) - radii[slot] ** 2)
        root = np.sqrt(np.maximum(disc, 0.0))
        t_in, t_out = -b - root, -b + root
        live = (disc > 0) & (t_out > 0)
        t0 = np.maximum(t_in, 0.0)
        idx = np.nonzero(live)[0]
        start = origins[idx] + t0[idx, None] * d[idx] + offsets[slot[idx]]
        valid, t, prim, bary = self._intersect(start, d[idx], t_out[idx] - t0[idx])
        idx, t, prim, bary = idx[valid], t[valid], prim[valid], bary[valid]
        hit[idx] = True
        t_hit[idx] = t0[idx] + t
        # Interpolate in float64 on the model's own vertices: exactly on the triangle.
        for i in np.unique(obj_ids[idx]):
            sel = obj_ids[idx] == i
            obj = self.objects[int(i)]
            tri = obj.vertices[obj.faces[prim[sel]]]
            b1, b2 = bary[sel, 0:1], bary[sel, 1:2]
            p0[idx[sel]] = tri[:, 0] * (1.0 - b1 - b2) + tri[:, 1] * b1 + tri[:, 2] * b2
        return hit, t_hit, p0

    def _intersect(self, origins, directions, maxt):
        mi = self._mi
        if self.variant.startswith("scalar"):
            return self._intersect_scalar(origins, directions, maxt)
        ray = mi.Ray3f(
            mi.Point3f(np.ascontiguousarray(origins.T, dtype=np.float32)),
            mi.Vector3f(np.ascontiguousarray(directions.T, dtype=np.float32)),
        )
        ray.maxt = mi.Float(maxt.astype(np.float32))
        pi = self.scene.ray_intersect_preliminary(ray, coherent=True)
        valid = pi.is_valid()
        import drjit as dr

        dr.eval(valid, pi.t, pi.prim_index, pi.prim_uv)
        ok = np.asarray(valid.numpy(), bool)
        # Fields of missed rays hold garbage (inf, NaN, UINT_MAX): read only the hits.
        t = np.zeros(len(ok))
        prim = np.zeros(len(ok), np.int64)
        bary = np.zeros((len(ok), 2))
        t[ok] = pi.t.numpy()[ok]
        prim[ok] = pi.prim_index.numpy()[ok]
        bary[ok] = pi.prim_uv.numpy().T[ok]
        return ok, t, prim, bary

    def _intersect_scalar(self, origins, directions, maxt):
        mi = self._mi
        n = len(origins)
        valid, t = np.zeros(n, bool), np.zeros(n)
        prim, bary = np.zeros(n, np.int64), np.zeros((n, 2))
        for k in range(n):
            ray = mi.Ray3f(mi.Point3f(*origins[k]), mi.Vector3f(*directions[k]))
            ray.maxt = float(maxt[k])
            pi = self.scene.ray_intersect_preliminary(ray)
            if pi.is_valid():
                valid[k], t[k], prim[k] = True, pi.t, pi.prim_index
                bary[k] = pi.prim_uv
        return valid, t, prim, bary

    def projected_window(
        self, obj_id: int, K: np.ndarray, R: np.ndarray, t: np.ndarray, window: tuple
    ) -> tuple[int, int, int, int] | None:
        """Integer pixel box (u0, v0, u1, v1), exclusive ends, covering the object's projection,
        clipped to window = (u0, v0, u1, v1); None when the object is entirely behind the camera."""
        hull = self.objects[obj_id].hull_vertices @ R.T + t
        if (hull[:, 2] <= 1e-6).all():
            return None
        if (hull[:, 2] <= 1e-6).any():
            return window  # straddles the camera plane: projection unbounded
        uvw = hull @ K.T
        uv = uvw[:, :2] / uvw[:, 2:3]
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        box = (max(u0, window[0]), max(v0, window[1]), min(u1, window[2]), min(v1, window[3]))
        return box if box[0] < box[2] and box[1] < box[3] else None

    def cast_frame(
        self,
        K: np.ndarray,
        poses: list[tuple[np.ndarray, np.ndarray]],
        obj_ids: list[int],
        width: int,
        height: int,
        margin: int = 0,
    ) -> FrameHits:
        """Cast every instance of a frame alone, in one ray-cast call.

        K: (3, 3) pixels; poses: per instance (R (3, 3), t (3,) mm), model to camera; obj_ids:
        per instance. margin: how many image widths/heights the canvas extends on each side
        (1 gives BOP's 3x canvas for px_count_all). Pixel centres sit at integer (u, v).
        """
        K = check_intrinsics(K)
        window = (-margin * width, -margin * height, (1 + margin) * width, (1 + margin) * height)
        us, vs, ks, rows_o, rows_d, ids = [], [], [], [], [], []
        for k, ((R, t), obj_id) in enumerate(zip(poses, obj_ids)):
            R, t = check_pose(R, t)
            box = self.projected_window(int(obj_id), K, R, t, window)
            if box is None:
                continue
            uu, vv = np.meshgrid(np.arange(box[0], box[2]), np.arange(box[1], box[3]))
            uu, vv = uu.ravel(), vv.ravel()
            dirs = pixel_rays(K, uu, vv) @ R  # Rᵀ d, row-wise
            us.append(uu)
            vs.append(vv)
            ks.append(np.full(len(uu), k, np.int32))
            rows_o.append(np.broadcast_to(-R.T @ t, (len(uu), 3)))
            rows_d.append(dirs)
            ids.append(np.full(len(uu), int(obj_id)))
        n_inst = len(poses)
        if not us:
            empty = np.zeros(0, np.int32)
            return FrameHits(empty, empty, empty, np.zeros((0, 3)), np.zeros(0), np.zeros(n_inst + 1, np.int64))
        u, v, inst = np.concatenate(us), np.concatenate(vs), np.concatenate(ks)
        obj = np.concatenate(ids)
        hit, _, p0 = self.cast(obj, np.concatenate(rows_o), np.concatenate(rows_d))
        u, v, inst, p0 = u[hit], v[hit], inst[hit], p0[hit]
        z = np.empty(len(inst))
        for k, (R, t) in enumerate(poses):
            sel = inst == k
            z[sel] = p0[sel] @ np.asarray(R, float)[2] + float(np.asarray(t, float).reshape(3)[2])
        offsets = np.searchsorted(inst, np.arange(n_inst + 1)).astype(np.int64)
        return FrameHits(inst, u.astype(np.int32), v.astype(np.int32), p0, z, offsets)
