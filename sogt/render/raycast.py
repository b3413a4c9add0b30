"""The exact GT ray-cast pass: every instance cast alone, one Mitsuba call per wave of rays.

Each object sits once in an 'atlas' scene, at its own grid cell far enough from the others
that their bounding spheres are disjoint. A ray meant for an instance is expressed in that
object's model frame and clipped to its bounding sphere, so it can only ever meet that
object. The frame's first-hit map is then the nearest of these per-instance hits
(`sogt.gt.first_hit`), which equals casting against all instances together.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np

from ..arrays import NUMPY_OPS, drjit_ops, numpy_pixel_map
from ..camera import camera_center_in_model, check_intrinsics, check_poses
from ..catalog.mesh import ObjectModel
from ..gt.selfocc import q0_columns
from ..linalg import matvec
from .variant import device_array
from .variant import mesh_buffer as _buffer
from .variant import set_variant


@dataclass
class FrameHits:
    """The rays of every instance of a frame cast alone, in dense windows.

    In the image, instance k's rays cover windows[k] = (u0, v0, u1, v1) (exclusive ends; None
    when no ray can meet it), laid out row-major in rows offsets[k]:offsets[k+1] of:
    hit (N,) bool, the ray hits; values (N, 4 or 10) float64: camera-frame depth z (mm), the
    model-frame surface point P0 (3, mm) and, with Q0, SO-Pose's Q0 channels (6, mm), as
    `sogt.gt.q0_from_p0` gives them for the object's cuboid Ω; q_valid (N, 3) bool, each
    plane's validity (None without Q0). Rays that miss hold zeros (False). z_cells, p0_cells,
    q6_cells and valid_cells are column views of them.
    In the canvas margin outside the image, where only the silhouette counts (BOP's
    px_count_all and bbox_obj): margin_inst, margin_u, margin_v (M,) int32 of the rays that
    hit, sorted by instance, and margin_offsets (n + 1,).
    The hits alone, compacted (`inst`, `u`, `v`, `p0`, ...), are derived on first use.
    """

    windows: list
    offsets: np.ndarray
    hit: np.ndarray
    values: np.ndarray
    q_valid: np.ndarray | None
    margin_inst: np.ndarray
    margin_u: np.ndarray
    margin_v: np.ndarray
    margin_offsets: np.ndarray
    _compact: dict | None = field(default=None, repr=False)

    z_cells = property(lambda self: self._contiguous_z())
    p0_cells = property(lambda self: self.values[:, 1:4])
    q6_cells = property(lambda self: self.values[:, 4:10] if self.q_valid is not None else None)
    valid_cells = property(lambda self: self.q_valid)

    def _contiguous_z(self) -> np.ndarray:
        # The z-buffer compares depths window by window: contiguous, that costs half.
        if self._compact is None:
            self._compact = {}
        if "z_cells" not in self._compact:
            self._compact["z_cells"] = np.ascontiguousarray(self.values[:, 0])
        return self._compact["z_cells"]

    def window(self, k: int) -> tuple[tuple[int, int, int, int], slice] | tuple[None, None]:
        """((u0, v0, u1, v1), cell slice) of instance k's window, or (None, None)."""
        box = self.windows[k]
        return (box, slice(int(self.offsets[k]), int(self.offsets[k + 1]))) if box is not None else (None, None)

    def cells(self, columns: np.ndarray, k: int) -> np.ndarray:
        """Instance k's window of columns (N,) or (N, C) (hit, z_cells, p0_cells, ...) as an
        (h, w) or (h, w, C) view."""
        (u0, v0, u1, v1), sl = self.window(k)
        return columns[sl].reshape((v1 - v0, u1 - u0) + columns.shape[1:])

    def hit_window(self, k: int) -> np.ndarray:
        """(h, w) bool: which of instance k's window pixels its ray hits."""
        return self.cells(self.hit, k)

    def _compacted(self) -> dict:
        if self._compact is None or "inst" not in self._compact:
            where = np.flatnonzero(self.hit)
            counts = np.diff(self.offsets)
            inst = np.repeat(np.arange(len(counts), dtype=np.int32), counts)
            u = np.empty(len(self.hit), np.int32)
            v = np.empty(len(self.hit), np.int32)
            for k, box in enumerate(self.windows):
                if box is not None:
                    sl, (u0, v0, u1, v1) = slice(int(self.offsets[k]), int(self.offsets[k + 1])), box
                    u[sl] = np.tile(np.arange(u0, u1, dtype=np.int32), v1 - v0)
                    v[sl] = np.repeat(np.arange(v0, v1, dtype=np.int32), u1 - u0)
            stack = lambda columns: None if columns is None else columns[where]  # noqa: E731
            self._compact = {**(self._compact or {}), "inst": inst[where], "u": u[where], "v": v[where],
                             "z": self.z_cells[where],
                             "p0": stack(self.p0_cells), "q6": stack(self.q6_cells),
                             "valid": stack(self.valid_cells),
                             "offsets": np.searchsorted(inst[where], np.arange(len(counts) + 1)).astype(np.int64)}
        return self._compact

    # The hits alone, grouped by instance, row-major: inst, u, v (M,) int32, p0 (M, 3), z (M,)
    # float64, q6 (M, 6), valid (M, 3) (None without with_q0); instance k owns rows of(k).
    inst = property(lambda self: self._compacted()["inst"])
    u = property(lambda self: self._compacted()["u"])
    v = property(lambda self: self._compacted()["v"])
    z = property(lambda self: self._compacted()["z"])
    p0 = property(lambda self: self._compacted()["p0"])
    q6 = property(lambda self: self._compacted()["q6"])
    valid = property(lambda self: self._compacted()["valid"])
    hit_offsets = property(lambda self: self._compacted()["offsets"])

    def of(self, k: int) -> slice:
        """Rows of instance k's hits in the compacted arrays."""
        return slice(int(self.hit_offsets[k]), int(self.hit_offsets[k + 1]))

    def margin_of(self, k: int) -> slice:
        return slice(int(self.margin_offsets[k]), int(self.margin_offsets[k + 1]))

    @property
    def margin(self) -> tuple:
        """(inst, u, v) of the hits in the canvas margin."""
        return self.margin_inst, self.margin_u, self.margin_v


def _model_direction(xp, u, v, slot, Kinv, R_columns):
    """(R, d): instance slot's rotation (9 columns, row-major) and the model-frame direction
    Rᵀ K⁻¹ [u, v, 1]ᵀ (3 columns, unnormalised) of pixel (u, v)'s ray."""
    cam = [Kinv[3 * i] * u + Kinv[3 * i + 1] * v + Kinv[3 * i + 2] for i in range(3)]
    R = [xp.gather(R_columns[k], slot) for k in range(9)]
    return R, [R[i] * cam[0] + R[3 + i] * cam[1] + R[6 + i] * cam[2] for i in range(3)]


def instance_rays(xp, u, v, slot, Kinv, params):
    """Model-frame rays of pixels (u, v) for instance `slot`, clipped to its bounding sphere.

    Written once for numpy and drjit arrays alike (xp supplies sqrt, maximum, gather).
    Kinv: 9 floats, row-major. params: per-instance columns R (9, row-major), o0 (3, model
    frame), c (3, sphere centre), r (sphere radius), off (3, atlas offset).
    Returns (live, origin (3) in atlas coordinates, direction (3), maxt, t0).
    """
    _, d = _model_direction(xp, u, v, slot, Kinv, params["R"])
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


def surface_points(xp, u, v, slot, face, Kinv, params, planes):
    """Where the exact pixel ray of (u, v) for instance `slot` meets triangle `face`'s plane.

    Mitsuba names the triangle in float32; solving its plane in float64 puts P0 on both the
    pixel ray and the triangle to rounding. Written once for numpy and drjit arrays.
    Kinv: 9 floats, row-major. params: per-instance columns R (9, row-major), o0 (3), tz.
    planes: per-triangle columns normal (3, unnormalised) and level (normal · vertex).
    Returns (p0 (3), z): the model-frame point (mm) and its camera-frame depth (mm).
    """
    R, d = _model_direction(xp, u, v, slot, Kinv, params["R"])
    o = [xp.gather(params["o0"][i], slot) for i in range(3)]
    n = [xp.gather(planes["normal"][i], face) for i in range(3)]
    level = xp.gather(planes["level"], face)
    s = (level - (n[0] * o[0] + n[1] * o[1] + n[2] * o[2])) / (n[0] * d[0] + n[1] * d[1] + n[2] * d[2])
    p0 = [o[i] + s * d[i] for i in range(3)]
    z = R[6] * p0[0] + R[7] * p0[1] + R[8] * p0[2] + xp.gather(params["tz"], slot)
    return p0, z


def _hit_q0(xp, p0, slot, cols):
    """Q0 columns of hits p0 (3 columns), with each hit's instance columns gathered by slot."""
    take = lambda name: [xp.gather(c, slot) for c in cols[name]]  # noqa: E731
    return q0_columns(xp, p0, take("o0"), take("box_min"), take("box_max"))


# Rays per device call: a bound on the GT pass's transient memory (about 130 bytes a ray)
# whatever the frame, e.g. objects close to the camera or cut by the border of BOP's 3x canvas.
WAVE_RAYS = 1 << 18


def ray_waves(boxes: list, limit: int):
    """The pixel rays of (k, (u0, v0, u1, v1)) boxes, exclusive ends, as waves of at most
    `limit` rays (a box's rows split between waves as needed, one row at least), in box then
    row-major order: each wave is (u (M,), v (M,), k (M,)) int32."""
    pieces, size = [], 0
    for k, (u0, v0, u1, v1) in boxes:
        width = u1 - u0
        while v0 < v1:
            rows = min(v1 - v0, max(limit - size, 0) // width)
            if rows == 0 and size:
                yield _wave(pieces)
                pieces, size = [], 0
                continue
            rows = max(rows, 1)
            pieces.append((k, u0, u1, v0, v0 + rows))
            size += rows * width
            v0 += rows
    if pieces:
        yield _wave(pieces)


def _wave(pieces: list) -> tuple:
    u = [np.tile(np.arange(u0, u1, dtype=np.int32), v1 - v0) for _, u0, u1, v0, v1 in pieces]
    v = [np.repeat(np.arange(v0, v1, dtype=np.int32), u1 - u0) for _, u0, u1, v0, v1 in pieces]
    k = [np.full((u1 - u0) * (v1 - v0), k, np.int32) for k, u0, u1, v0, v1 in pieces]
    return np.concatenate(u), np.concatenate(v), np.concatenate(k)


def split_at_image(box, width: int, height: int) -> tuple:
    """(the part of a canvas box inside the image or None, [the parts around it]): boxes
    (u0, v0, u1, v1) with exclusive ends; the margin's parts are bands above and below the
    image across the box, then left and right of it beside the image."""
    u0, v0, u1, v1 = (int(c) for c in box)
    inner = (max(u0, 0), max(v0, 0), min(u1, width), min(v1, height))
    if not (inner[0] < inner[2] and inner[1] < inner[3]):
        return None, [box]
    bands = [(u0, v0, u1, inner[1]), (u0, inner[3], u1, v1),
             (u0, inner[1], inner[0], inner[3]), (inner[2], inner[1], u1, inner[3])]
    return inner, [b for b in bands if b[0] < b[2] and b[1] < b[3]]


def _no_hits(n_inst: int, with_q0: bool) -> FrameHits:
    empty = np.zeros(0, np.int32)
    none = np.zeros(n_inst + 1, np.int64)
    return FrameHits([None] * n_inst, none, np.zeros(0, bool), np.zeros((0, 10 if with_q0 else 4)),
                     np.zeros((0, 3), bool) if with_q0 else None, empty, empty, empty, none)


def _longest_ray(K: np.ndarray, window: tuple) -> float:
    """max |K⁻¹ [u, v, 1]ᵀ| over the window: |.|² is convex in (u, v), so a corner attains it."""
    corners = np.array([[u, v, 1.0] for u in (window[0], window[2]) for v in (window[1], window[3])])
    return float(np.linalg.norm(corners @ np.linalg.inv(K).T, axis=1).max())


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
        # Each object's bounding polytope, padded by repeating a vertex: (n, P, 3) mm.
        bounds = [obj.bound_vertices for obj in self.objects.values()]
        size = max(len(b) for b in bounds)
        self._bound = np.stack([np.concatenate([b, np.repeat(b[:1], size - len(b), axis=0)]) for b in bounds])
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
        self._planes = {"normal": np.concatenate(normals).T.copy(), "level": np.concatenate(levels)}
        self._face_start = np.concatenate([[0], np.cumsum([len(o.faces) for o in self.objects.values()])[:-1]])
        shapes = {"type": "scene"}
        self._bsdf = mi.load_dict({"type": "diffuse"})
        for s, obj_id in enumerate(self.obj_ids):
            shapes[f"obj_{obj_id}"] = self._mesh(s)
        self.scene = mi.load_dict(shapes)
        if self.variant.startswith("scalar"):
            self._ops = NUMPY_OPS
        else:
            import drjit as dr

            self._dr = dr
            self._ops = drjit_ops(dr)
            self._planes_dr = {
                "normal": [device_array(mi.Float64, c) for c in self._planes["normal"]],
                "level": device_array(mi.Float64, self._planes["level"]),
            }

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
        # One BSDF for all: each one a mesh held would join Mitsuba's registry, which every
        # kernel traced in this process (an RGB pass too) then dispatches over.
        mesh.set_bsdf(self._bsdf)
        return mesh

    def projected_windows(
        self, slots: np.ndarray, K: np.ndarray, Rs: np.ndarray, ts: np.ndarray, window: tuple
    ) -> list[tuple[int, int, int, int] | None]:
        """Per instance, the integer pixel box (u0, v0, u1, v1), exclusive ends, covering every
        pixel of window = (u0, v0, u1, v1) whose ray can meet it; None when no ray can.

        slots (n,) caster slots; Rs (n, 3, 3), ts (n, 3) mm: model-to-camera poses.
        """
        n = len(slots)
        centre = matvec(Rs, self.center[slots]) + ts
        rho = np.linalg.norm(centre, axis=1) - self.radius[slots]
        # A point of the window's frustum at distance >= rho from the camera has depth
        # z >= rho / longest_ray, so the part of a hull below that depth projects outside.
        near = rho / _longest_ray(K, window)
        cam = self._bound[slots] @ Rs.transpose(0, 2, 1) + ts[:, None]
        front = cam[..., 2] >= near[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.where(front[..., None], (cam @ K.T)[..., :2] / cam[..., 2:3], np.nan)
        lo, hi = np.fmin.reduce(uv, axis=1), np.fmax.reduce(uv, axis=1)
        boxes = []
        for k in range(n):
            if rho[k] <= 0:
                boxes.append(window)  # the camera is inside the bounding sphere
                continue
            if not front[k].any():
                boxes.append(None)
                continue
            if not front[k].all():
                # The polytope's section at z = near is the hull of its vertex pairs' crossings.
                a, b = cam[k][front[k]], cam[k][~front[k]]
                w = (near[k] - b[None, :, 2]) / (a[:, None, 2] - b[None, :, 2])
                cut = (b[None] + w[..., None] * (a[:, None] - b[None])).reshape(-1, 3) @ K.T
                cut_uv = cut[:, :2] / cut[:, 2:3]
                lo[k], hi[k] = np.minimum(lo[k], cut_uv.min(axis=0)), np.maximum(hi[k], cut_uv.max(axis=0))
            u0, v0 = np.floor(lo[k]).astype(int) - 1
            u1, v1 = np.ceil(hi[k]).astype(int) + 2
            box = (max(u0, window[0]), max(v0, window[1]), min(u1, window[2]), min(v1, window[3]))
            boxes.append(box if box[0] < box[2] and box[1] < box[3] else None)
        return boxes

    def cast_frame(
        self,
        K: np.ndarray,
        poses: list[tuple[np.ndarray, np.ndarray]],
        obj_ids: list[int],
        width: int,
        height: int,
        margin: int = 0,
        with_q0: bool = False,
    ) -> FrameHits:
        """Cast every instance of a frame alone: one ray-cast kernel per wave of WAVE_RAYS rays.

        K: (3, 3) pixels; poses: per instance (R (3, 3), t (3,) mm), model to camera; obj_ids:
        per instance. margin: how many image widths/heights the canvas extends on each side
        (1 gives BOP's 3x canvas for px_count_all). Pixel centres sit at integer (u, v).
        with_q0: also derive every hit's Q0 (FrameHits.q6_cells, .valid_cells) in the same kernel.
        """
        K = check_intrinsics(K)
        n_inst = len(poses)
        canvas = (-margin * width, -margin * height, (1 + margin) * width, (1 + margin) * height)
        if not poses:
            return _no_hits(0, with_q0)
        Rs, ts = check_poses([R for R, _ in poses], [t for _, t in poses])
        slots = np.array([self.slot(obj_id) for obj_id in obj_ids])
        boxes = self.projected_windows(slots, K, Rs, ts, canvas)
        if all(box is None for box in boxes):
            return _no_hits(n_inst, with_q0)
        o0 = camera_center_in_model(Rs, ts)
        per_inst = {
            "R": Rs.reshape(n_inst, 9).T, "o0": o0.T, "c": self.center[slots].T,
            "r": self.radius[slots], "off": self.offset[slots].T,
        }
        solve = {"R": per_inst["R"], "o0": per_inst["o0"], "tz": ts[:, 2]}
        if with_q0:
            cuboids = [self.box(self.obj_ids[s]) for s in slots]
            solve["box_min"] = np.array([lo for lo, _ in cuboids]).T
            solve["box_max"] = np.array([hi for _, hi in cuboids]).T
        face_start = self._face_start[slots]
        Kinv = np.linalg.inv(K).ravel()
        windows, outside = [], []
        for k, box in enumerate(boxes):
            inner, bands = split_at_image(box, width, height) if box is not None else (None, [])
            windows.append(inner)
            outside += [(k, band) for band in bands]
        inside = [(k, box) for k, box in enumerate(windows) if box is not None]
        n_inside = sum((b[2] - b[0]) * (b[3] - b[1]) for _, b in inside)
        # The image's rays, then the margin's, in the same waves: the margin's need only their
        # hit flags, which is cheaper than a kernel of their own.
        parts, margin_parts, cast = [], [], 0
        for u, v, inst in ray_waves(inside + outside, WAVE_RAYS):
            image = max(0, min(len(u), n_inside - cast))
            hit, values, q_valid = self._intersect(u, v, inst, image, Kinv, per_inst, solve, face_start)
            if image:
                parts.append((hit[:image], values[:image], None if q_valid is None else q_valid[:image]))
            where = image + np.flatnonzero(hit[image:])
            margin_parts.append((inst[where], u[where], v[where]))
            cast += len(u)
        if not parts:
            parts = [(np.zeros(0, bool), np.zeros((0, 10 if with_q0 else 4)), np.zeros((0, 3), bool) if with_q0 else None)]
        hit, values, q_valid = (None if group[0] is None else np.concatenate(group) if len(parts) > 1 else group[0]
                                for group in zip(*parts))
        areas = [0 if b is None else (b[2] - b[0]) * (b[3] - b[1]) for b in windows]
        offsets = np.concatenate([[0], np.cumsum(areas)]).astype(np.int64)
        if margin_parts:
            m_inst, m_u, m_v = (np.concatenate(c) for c in zip(*margin_parts))
            # The bands of an instance come one after another: sort by instance, stably.
            order = np.argsort(m_inst, kind="stable")
            m_inst, m_u, m_v = m_inst[order], m_u[order], m_v[order]
        else:
            m_inst = m_u = m_v = np.zeros(0, np.int32)
        margin_offsets = np.searchsorted(m_inst, np.arange(n_inst + 1)).astype(np.int64)
        return FrameHits(windows, offsets, hit, values, q_valid, m_inst, m_u, m_v, margin_offsets)

    def _intersect(self, u, v, inst, image: int, Kinv, per_inst, solve, face_start):
        """One wave of rays (pixels u, v (M,) of instances inst (M,)), the first `image` of
        them in the image: hit (M,) bool; for those in the image values (M, 4 or 10) float64,
        each hit's depth and P0 and, with the cuboids in `solve`, Q0's 6 channels, and
        q_valid (M, 3) bool, each plane's validity (None without the cuboids); zeros where a
        ray misses or lies in the margin, whose rays need their hit flags alone.
        per_inst: instance_rays' columns (float32 on the device); solve: surface_points'
        columns (float64); face_start (n,): each instance's first row in the plane table.
        """
        if self._ops is NUMPY_OPS:
            return self._intersect_scalar(u, v, inst, image, Kinv, per_inst, solve, face_start)
        mi, dr = self._mi, self._dr
        opaque = self._opaque

        def columns(table, kind, dtype):
            return {k: ([opaque(c, kind, dtype) for c in a] if np.ndim(a) == 2 else opaque(a, kind, dtype))
                    for k, a in table.items()}

        if len(u) == 1:  # one-element arrays are literals compiled into the kernel: two at least
            u, v, inst = (np.repeat(a, 2) for a in (u, v, inst))
            out = self._intersect(u, v, inst, 2 * image, Kinv, per_inst, solve, face_start)
            return tuple(None if c is None else c[:1] for c in out)
        u32, v32, slot = device_array(mi.Float, u), device_array(mi.Float, v), device_array(mi.UInt32, inst)
        live, origin, d, maxt, _ = instance_rays(
            self._ops, u32, v32, slot, self._constants(Kinv, mi.Float, np.float32),
            columns(per_inst, mi.Float, np.float32),
        )
        ray = mi.Ray3f(mi.Point3f(*origin), mi.Vector3f(*d))
        ray.maxt = dr.select(live, maxt, 0.0)
        pi = self.scene.ray_intersect_preliminary(ray, coherent=False, active=live)
        valid = live & pi.is_valid()
        dr.eval(valid, pi.prim_index)
        # The exact re-solve and Q0 of the image's hits alone (the fields of missed rays hold
        # garbage, UINT_MAX), in a second kernel that writes them into their rows of the wave.
        with_q0 = "box_min" in solve
        n = len(u)
        values = dr.zeros(mi.Float64, (10 if with_q0 else 4) * n)
        q_valid = dr.zeros(mi.Bool, 3 * n) if with_q0 else None
        first_margin = self._constants([image], mi.UInt32, np.uint32)[0]
        hit = dr.compress(valid & (dr.arange(mi.UInt32, n) < first_margin))
        if dr.width(hit):
            slot = dr.gather(mi.UInt32, slot, hit)
            face = dr.gather(mi.UInt32, opaque(face_start, mi.UInt32, np.uint32), slot) + dr.gather(
                mi.UInt32, pi.prim_index, hit)
            solve_cols = columns(solve, mi.Float64, np.float64)
            p0, z = surface_points(
                self._ops, mi.Float64(dr.gather(mi.Float, u32, hit)), mi.Float64(dr.gather(mi.Float, v32, hit)),
                slot, face, self._constants(Kinv, mi.Float64, np.float64), solve_cols, self._planes_dr)
            floats = [z, *p0]
            # One scatter per array, of all its columns (a scatter per column into one array
            # would launch a kernel each): the host sees (n, C) rows without a copy.
            nested = sys.modules[mi.Float64.__module__]
            if with_q0:
                channels, ok = _hit_q0(self._ops, p0, slot, solve_cols)
                floats += list(channels)
                dr.scatter(q_valid, nested.ArrayXb(*ok), hit)
            dr.scatter(values, nested.ArrayXf64(*floats), hit)
        dr.eval(values, q_valid)
        return (np.asarray(valid), np.asarray(values).reshape(n, -1),
                None if q_valid is None else np.asarray(q_valid).reshape(n, 3))

    def _opaque(self, a, kind, dtype):
        """A device array of a's values. Opaque, so that new poses and cameras reuse the
        compiled kernel; drjit treats one-element arrays as literals, hence the padding."""
        a = np.asarray(a, dtype).ravel()
        x = device_array(kind, np.append(a, a[-1:]) if a.size == 1 else a)
        self._dr.make_opaque(x)
        return x

    def _constants(self, values, kind, dtype) -> list:
        """Per-call floats as kernel inputs rather than literals compiled into the kernel."""
        buffer = self._opaque(values, kind, dtype)
        return [self._dr.gather(kind, buffer, self._mi.UInt32(i)) for i in range(len(values))]

    def pixel_map(self, fn, constants, width: int, rows: int) -> np.ndarray:
        """(rows, width) float64 fn(xp, u, v, constants) at every pixel centre (u, v), in one
        device kernel (`numpy_pixel_map` on the scalar variant). constants: floats that change
        from call to call, passed so that the kernel compiles once."""
        if self._ops is NUMPY_OPS:
            return numpy_pixel_map(fn, constants, width, rows)
        mi, dr = self._mi, self._dr
        lane = dr.arange(mi.UInt32, width * rows)
        out = fn(self._ops, mi.Float64(lane % width), mi.Float64(lane // width),
                 self._constants(constants, mi.Float64, np.float64))
        dr.eval(out)
        return out.numpy().reshape(rows, width)

    def _intersect_scalar(self, u, v, inst, image: int, Kinv, per_inst, solve, face_start):
        mi = self._mi
        live, origin, d, maxt, _ = instance_rays(NUMPY_OPS, u.astype(float), v.astype(float), inst, Kinv, per_inst)
        hit, prim = [], []
        for k in np.nonzero(live)[0]:
            ray = mi.Ray3f(mi.Point3f(*(float(o[k]) for o in origin)), mi.Vector3f(*(float(x[k]) for x in d)))
            ray.maxt = float(maxt[k])
            pi = self.scene.ray_intersect_preliminary(ray)
            if pi.is_valid():
                hit.append(k)
                prim.append(int(pi.prim_index))
        hit, prim = np.array(hit, np.int64), np.array(prim, np.int64)
        flag = np.zeros(len(u), bool)
        flag[hit] = True
        prim, hit = prim[hit < image], hit[hit < image]
        face = face_start[inst[hit]] + prim
        p0, z = surface_points(NUMPY_OPS, u[hit].astype(float), v[hit].astype(float), inst[hit], face, Kinv,
                               solve, self._planes)
        floats = [z, *p0]
        values, q_valid = np.zeros((len(u), 10 if "box_min" in solve else 4)), None
        if "box_min" in solve:
            with np.errstate(divide="ignore", invalid="ignore"):
                channels, ok = _hit_q0(NUMPY_OPS, p0, inst[hit], solve)
            floats += list(channels)
            q_valid = np.zeros((len(u), 3), bool)
            q_valid[hit] = np.stack(ok, axis=1)
        values[hit] = np.stack(floats, axis=1)
        return flag, values, q_valid
