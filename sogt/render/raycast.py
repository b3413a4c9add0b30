"""The exact GT ray-cast pass: every instance cast alone, all in one Mitsuba call per frame.

Each object sits once in an 'atlas' scene, at its own grid cell far enough from the others
that their bounding spheres are disjoint. A ray meant for an instance is expressed in that
object's model frame and clipped to its bounding sphere, so it can only ever meet that
object. The frame's first-hit map is then the nearest of these per-instance hits
(`sogt.gt.first_hit`), which equals casting against all instances together.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ..camera import check_intrinsics, check_pose
from ..catalog.mesh import ObjectModel
from .variant import mesh_buffer as _buffer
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


def instance_rays(xp, u, v, slot, Kinv, params):
    """Model-frame rays of pixels (u, v) for instance `slot`, clipped to its bounding sphere.

    Written once for numpy and drjit arrays alike (xp supplies sqrt, maximum, gather).
    Kinv: 9 floats, row-major. params: per-instance columns R (9, row-major), o0 (3, model
    frame), c (3, sphere centre), r (sphere radius), off (3, atlas offset).
    Returns (live, origin (3) in atlas coordinates, direction (3), maxt, t0).
    """
    cam = [Kinv[3 * i] * u + Kinv[3 * i + 1] * v + Kinv[3 * i + 2] for i in range(3)]
    R = [xp.gather(params["R"][k], slot) for k in range(9)]
    # Rᵀ d: the model-frame direction.
    d = [R[i] * cam[0] + R[3 + i] * cam[1] + R[6 + i] * cam[2] for i in range(3)]
    inv_len = 1.0 / xp.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    d = [x * inv_len for x in d]
    o = [xp.gather(params["o0"][i], slot) for i in range(3)]
    oc = [o[i] - xp.gather(params["c"][i], slot) for i in range(3)]
    r = xp.gather(params["r"], slot)
    b = d[0] * oc[0] + d[1] * oc[1] + d[2] * oc[2]
    disc = b * b - (oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - r * r)
    root = xp.sqrt(xp.maximum(disc, 0.0))
    t_out = -b + root
    t0 = xp.maximum(-b - root, 0.0)
    live = (disc > 0) & (t_out > 0)
    origin = [o[i] + t0 * d[i] + xp.gather(params["off"][i], slot) for i in range(3)]
    return live, origin, d, t_out - t0, t0


NUMPY_OPS = SimpleNamespace(sqrt=np.sqrt, maximum=np.maximum, gather=lambda a, i: a[i])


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
        n = len(self.obj_ids)
        self.center = np.zeros((n, 3))
        self.radius = np.zeros(n)
        for s, obj in enumerate(self.objects.values()):
            lo, hi = obj.vertices.min(axis=0), obj.vertices.max(axis=0)
            self.center[s] = (lo + hi) / 2.0
            # A little slack so that grazing rays are not clipped away.
            self.radius[s] = np.linalg.norm(obj.vertices - self.center[s], axis=1).max() * 1.001 + 1e-3
        cell = 2.5 * self.radius.max()
        side = int(np.ceil(n ** (1 / 3)))
        grid = np.array([[s % side, (s // side) % side, s // (side * side)] for s in range(n)], float)
        self.offset = grid * cell - self.center
        # Every triangle's plane (n·x = n·v0, n unnormalised) in float64, in one table.
        normals, levels = [], []
        for obj in self.objects.values():
            tri = obj.vertices[obj.faces]
            n_f = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            normals.append(n_f)
            levels.append(np.einsum("ij,ij->i", n_f, tri[:, 0]))
        self._plane_normal = np.concatenate(normals)
        self._plane_level = np.concatenate(levels)
        self._face_start = np.concatenate([[0], np.cumsum([len(o.faces) for o in self.objects.values()])[:-1]])
        shapes = {"type": "scene"}
        for s, obj_id in enumerate(self.obj_ids):
            shapes[f"obj_{obj_id}"] = self._mesh(s)
        self.scene = mi.load_dict(shapes)
        if self.variant.startswith("scalar"):
            self._ops = NUMPY_OPS
        else:
            import drjit as dr

            self._dr = dr
            self._ops = SimpleNamespace(
                sqrt=dr.sqrt, maximum=dr.maximum, gather=lambda a, i: dr.gather(mi.Float, a, i)
            )

    def slot(self, obj_id: int) -> int:
        return self.obj_ids.index(int(obj_id))

    def box(self, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(box_min (3,), box_max (3,)) of the object's cuboid Ω, mm."""
        obj = self.objects[obj_id]
        return obj.box_min, obj.box_max

    def _mesh(self, s: int):
        mi = self._mi
        obj = self.objects[self.obj_ids[s]]
        vertices = (obj.vertices + self.offset[s]).astype(np.float32)
        mesh = mi.Mesh(
            f"obj_{self.obj_ids[s]}", vertex_count=len(vertices), face_count=len(obj.faces),
            has_vertex_normals=False, has_vertex_texcoords=False,
        )
        params = mi.traverse(mesh)
        params["vertex_positions"] = _buffer(params, "vertex_positions", vertices.ravel())
        params["faces"] = _buffer(params, "faces", obj.faces.astype(np.uint32).ravel())
        params.update()
        return mesh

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
        n_inst = len(poses)
        window = (-margin * width, -margin * height, (1 + margin) * width, (1 + margin) * height)
        Rs, ts, slots, us, vs, ks = [], [], [], [], [], []
        for k, ((R, t), obj_id) in enumerate(zip(poses, obj_ids)):
            R, t = check_pose(R, t)
            Rs.append(R)
            ts.append(t)
            slots.append(self.slot(obj_id))
            box = self.projected_window(int(obj_id), K, R, t, window)
            if box is None:
                continue
            w, h = box[2] - box[0], box[3] - box[1]
            idx = np.arange(w * h)
            us.append(box[0] + idx % w)
            vs.append(box[1] + idx // w)
            ks.append(np.full(w * h, k, np.int32))
        if not us:
            empty = np.zeros(0, np.int32)
            return FrameHits(empty, empty, empty, np.zeros((0, 3)), np.zeros(0), np.zeros(n_inst + 1, np.int64))
        u, v, inst = np.concatenate(us), np.concatenate(vs), np.concatenate(ks)
        Rs, ts, slots = np.array(Rs), np.array(ts), np.array(slots)
        o0 = -np.einsum("kji,kj->ki", Rs, ts)
        per_inst = {
            "R": Rs.reshape(n_inst, 9).T, "o0": o0.T, "c": self.center[slots].T,
            "r": self.radius[slots], "off": self.offset[slots].T,
        }
        hit, prim = self._intersect(u, v, inst, np.linalg.inv(K).ravel(), per_inst)
        u, v, inst = u[hit], v[hit], inst[hit]
        offsets = np.searchsorted(inst, np.arange(n_inst + 1)).astype(np.int64)
        # Mitsuba names the triangle; the point is then solved in float64 where the exact pixel
        # ray meets that triangle's plane, so P0 lies on both to rounding.
        Kinv_T = np.linalg.inv(K).T
        p0 = np.empty((len(u), 3))
        z = np.empty(len(u))
        face = self._face_start[slots[inst]] + prim
        for k in range(n_inst):
            sl = slice(offsets[k], offsets[k + 1])
            if sl.start == sl.stop:
                continue
            uv1 = np.ones((sl.stop - sl.start, 3))
            uv1[:, 0], uv1[:, 1] = u[sl], v[sl]
            dirs = uv1 @ (Kinv_T @ Rs[k])  # Rᵀ K⁻¹ [u, v, 1]ᵀ, row-wise
            normal = self._plane_normal[face[sl]]
            s = (self._plane_level[face[sl]] - normal @ o0[k]) / np.einsum("ij,ij->i", normal, dirs)
            p0[sl] = o0[k] + s[:, None] * dirs
            z[sl] = p0[sl] @ Rs[k, 2] + ts[k, 2]
        return FrameHits(inst, u.astype(np.int32), v.astype(np.int32), p0, z, offsets)

    def _intersect(self, u, v, inst, Kinv, per_inst):
        """Hit mask (N,) and the triangle index (M,) of each hit."""
        if self._ops is NUMPY_OPS:
            return self._intersect_scalar(u.astype(float), v.astype(float), inst, Kinv, per_inst)
        mi, dr = self._mi, self._dr
        def opaque(a):
            # Opaque, so that new poses and cameras reuse the compiled kernel; drjit treats
            # one-element arrays as literals, hence the padding.
            a = np.ascontiguousarray(a, np.float32)
            x = mi.Float(np.append(a, a[-1:]) if a.size == 1 else a)
            dr.make_opaque(x)
            return x

        cols = {k: ([opaque(c) for c in a] if a.ndim == 2 else opaque(a)) for k, a in per_inst.items()}
        Kinv = [dr.gather(mi.Float, opaque(Kinv), mi.UInt32(i)) for i in range(9)]
        live, origin, d, maxt, _ = instance_rays(
            self._ops, mi.Float(u.astype(np.float32)), mi.Float(v.astype(np.float32)),
            mi.UInt32(inst.astype(np.uint32)), Kinv, cols,
        )
        ray = mi.Ray3f(mi.Point3f(*origin), mi.Vector3f(*d))
        ray.maxt = dr.select(live, maxt, 0.0)
        pi = self.scene.ray_intersect_preliminary(ray, coherent=False, active=live)
        valid = live & pi.is_valid()
        dr.eval(valid, pi.prim_index)
        ok = np.asarray(valid.numpy(), bool)
        # Fields of missed rays hold garbage (UINT_MAX): read only the hits.
        return ok, pi.prim_index.numpy()[ok].astype(np.int64)

    def _intersect_scalar(self, u, v, inst, Kinv, per_inst):
        mi = self._mi
        live, origin, d, maxt, _ = instance_rays(NUMPY_OPS, u, v, inst, Kinv, per_inst)
        ok = np.zeros(len(u), bool)
        prim = []
        for k in np.nonzero(live)[0]:
            ray = mi.Ray3f(mi.Point3f(*(float(o[k]) for o in origin)), mi.Vector3f(*(float(x[k]) for x in d)))
            ray.maxt = float(maxt[k])
            pi = self.scene.ray_intersect_preliminary(ray)
            if pi.is_valid():
                ok[k] = True
                prim.append(int(pi.prim_index))
        return ok, np.array(prim, np.int64)
