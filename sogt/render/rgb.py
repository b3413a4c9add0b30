"""The RGB pass: a Mitsuba path-traced image per camera, with BOP's pixel-centre convention.

The Mitsuba scene is built in metres. Its cameras reproduce K: the focal length sets the
field of view and the principal point is shifted by half a pixel, because Mitsuba puts pixel
centres at +0.5 where BOP puts them at integers. Mitsuba's pinhole has square pixels and
refuses scaled camera frames, so fx != fy is rendered with f = sqrt(fx fy): the image is off by
at most |fx - fy| / (2 f) x half the image size (0.24 px for LM's K, 0.08 px for YCB-V's).
The GT pass uses K exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Camera, camera_center_in_model, transform
from ..catalog.mesh import ObjectModel
from ..scene.material import RoomMaterial
from .variant import device_array
from .variant import mesh_buffer as _buffer
from .variant import require_path_tracer, set_variant

M = 1e-3  # mm -> m

# sRGB-encoded byte -> linear, as a table: Python's float power is libm's, which rounds alike
# on every CPU; numpy's vectorised power may not.
_LINEAR = np.array([c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4
                    for c in (np.arange(256) / 255.0).tolist()], np.float32)


def linear_from_srgb(colors: np.ndarray) -> np.ndarray:
    """(..., 3) float32 linear RGB of sRGB colours in [0, 1] (quantised to 8 bits, as they
    come from PLY files; Blender, hence BlenderProc, reads byte colours as sRGB too)."""
    return _LINEAR[np.rint(np.clip(colors, 0.0, 1.0) * 255.0).astype(np.int64)]


def srgb_bitmap(data: np.ndarray):
    """A Mitsuba Bitmap of (H, W, 3) sRGB-encoded colours (uint8, or float in [0, 1]) that a
    bitmap texture with raw=False decodes to linear: a float Bitmap is taken as linear
    unless it is marked sRGB."""
    import mitsuba as mi

    # A writeable copy: nanobind refuses read-only arrays (cached models are frozen).
    bitmap = mi.Bitmap(np.array(data, dtype=np.uint8 if data.dtype == np.uint8 else np.float32, order="C"))
    bitmap.set_srgb_gamma(True)
    return bitmap


def camera_to_world_mitsuba(R_w2c: np.ndarray, t_w2c: np.ndarray) -> np.ndarray:
    """(4, 4) Mitsuba to_world (metres) of an OpenCV camera.

    Mitsuba's camera looks along +z with x left and y up; OpenCV's has x right and y down.
    """
    R_c2w = R_w2c.T
    position = camera_center_in_model(R_w2c, t_w2c) * M
    T = np.eye(4)
    T[:3, 0] = -R_c2w[:, 0]
    T[:3, 1] = -R_c2w[:, 1]
    T[:3, 2] = R_c2w[:, 2]
    T[:3, 3] = position
    return T


def sensor_dict(R_w2c, t_w2c, K, width, height, spp):
    import mitsuba as mi

    focal = math.sqrt(K[0, 0] * K[1, 1])
    # math.atan, not np.arctan: numpy's AVX-512 arctan rounds differently from other CPUs'.
    fov = math.degrees(2 * math.atan(width / (2 * focal)))
    return {
        "type": "perspective",
        "fov": float(fov),
        "fov_axis": "x",
        # BOP's pixel (u, v) is centred at integer coordinates, Mitsuba's at +0.5; Mitsuba's
        # offsets move the image the other way (tests/jobs/test_render.py checks the alignment).
        "principal_point_offset_x": float(-(K[0, 2] + 0.5 - width / 2) / width),
        "principal_point_offset_y": float(-(K[1, 2] + 0.5 - height / 2) / height),
        "near_clip": 0.01,
        "far_clip": 100.0,
        "to_world": mi.ScalarTransform4f(camera_to_world_mitsuba(R_w2c, t_w2c).tolist()),
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                 "rfilter": {"type": "box"}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": int(spp)},
    }


# Textures of the object set share one atlas, each at most this many texels a side: the
# room's maps have the same bound (docs/performance.md), and a 640x480 view rarely shows an
# object over 300 pixels wide.
MAX_OBJECT_TEXELS = 1024
# Texels of edge colour around each texture in the atlas, so bilinear lookups at a texture's
# border never reach its neighbour.
ATLAS_PAD = 4


@dataclass(frozen=True, eq=False)
class TextureAtlas:
    """The textures of an object set side by side in one sRGB image (H, W, 3) uint8; rects:
    obj_id -> (x0, y0, w, h) texels of that model's texture in it."""

    image: np.ndarray
    rects: dict

    def uv(self, obj_id: int, uv: np.ndarray) -> np.ndarray:
        """(V, 2) float32 atlas coordinates of a model's (V, 2) OBJ-style uv (v up), in
        Mitsuba's convention (v = 0 at image row 0)."""
        x0, y0, w, h = self.rects[obj_id]
        height, width = self.image.shape[:2]
        out = np.empty((len(uv), 2), np.float32)
        out[:, 0] = (x0 + np.clip(uv[:, 0], 0.0, 1.0) * w) / width
        out[:, 1] = (y0 + (1.0 - np.clip(uv[:, 1], 0.0, 1.0)) * h) / height
        return out


def _fits_atlas(obj: ObjectModel) -> bool:
    """Textured, with every uv inside [0, 1]: a texture that tiles needs its own repeat."""
    return obj.texture is not None and obj.uv is not None and bool(
        (obj.uv >= -1e-4).all() and (obj.uv <= 1.0 + 1e-4).all())


def texture_atlas(models: list[ObjectModel]) -> TextureAtlas | None:
    """One atlas of the models' textures that fit one (`_fits_atlas`), in obj_id order, each
    shrunk to at most MAX_OBJECT_TEXELS a side; None when there is none. The same models give
    the same atlas, so every drop of a run has the same scene structure (one kernel)."""
    from PIL import Image

    textures = {}
    for obj in sorted((m for m in models if _fits_atlas(m)), key=lambda m: m.obj_id):
        image = np.ascontiguousarray(obj.texture[..., :3], np.uint8)
        h, w = image.shape[:2]
        if max(h, w) > MAX_OBJECT_TEXELS:
            f = MAX_OBJECT_TEXELS / max(h, w)
            size = (max(1, round(w * f)), max(1, round(h * f)))
            image = np.asarray(Image.fromarray(image).resize(size, Image.Resampling.LANCZOS))
        textures[obj.obj_id] = image
    if not textures:
        return None
    pad = ATLAS_PAD
    # Shelves, as wide as the widest texture: a column of textures, most often just one or two.
    width = max(t.shape[1] for t in textures.values()) + 2 * pad
    rects, y = {}, 0
    for obj_id, t in textures.items():
        rects[obj_id] = (pad, y + pad, t.shape[1], t.shape[0])
        y += t.shape[0] + 2 * pad
    atlas = np.zeros((y, width, 3), np.uint8)
    for obj_id, t in textures.items():
        x0, y0, w, h = rects[obj_id]
        atlas[y0 - pad:y0 + h + pad, x0 - pad:x0 + w + pad] = np.pad(t, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    return TextureAtlas(atlas, rects)


def _object_bsdf(base_color) -> dict:
    """The BSDF every object shares: a principled BSDF whose base colour, roughness and
    specular come per vertex. Mitsuba's principled takes specular as one number, so the
    per-object specular s is a blend of the BSDF at 0 and at 1 with weight s: exact for the
    dielectric's Schlick F0 = 0.08 s, which is linear in s (tests/jobs/test_render.py)."""
    import mitsuba as mi

    roughness = mi.load_dict({"type": "mesh_attribute", "name": "vertex_roughness"})
    layers = {f"bsdf_{k}": {"type": "principled", "base_color": base_color, "roughness": roughness,
                            "specular": float(k)} for k in (0, 1)}
    return {"type": "twosided", "material": {
        "type": "blendbsdf", "weight": {"type": "mesh_attribute", "name": "vertex_specular"}, **layers}}


def object_meshes(layout, objset, atlas: TextureAtlas | None = None) -> dict:
    """The placed objects as a few Mitsuba meshes (metres), one per kind of base colour:
    vertex colours (a grey colour for models with neither colour nor texture, as
    BlenderProc's T-LESS and ITODD), the atlas of `texture_atlas(objset)`, and one per model
    whose texture does not fit an atlas. Few meshes and one BSDF per kind keep each drop's
    path tracer small to trace and the same kernel for every drop. JIT variants only
    (`require_path_tracer`)."""
    import mitsuba as mi
    import trimesh

    groups: dict = {}
    for p in layout.placements:
        obj = layout.model(objset, p.key)
        kind = ("atlas" if atlas is not None and obj.obj_id in atlas.rects and p.key not in layout.distractors
                else f"texture_{p.key}" if obj.texture is not None and obj.uv is not None else "colour")
        groups.setdefault(kind, []).append((obj, p))
    meshes = {}
    for kind in sorted(groups):
        parts = groups[kind]
        vertices = [transform(p.R, p.t, obj.vertices) * M for obj, p in parts]
        # Recomputed normals: stored ones can point inwards (the LINEMOD ape's do).
        normals = [trimesh.Trimesh(v, obj.faces, process=False).vertex_normals for v, (obj, _) in zip(vertices, parts)]
        starts = np.cumsum([0] + [len(v) for v in vertices])
        faces = np.concatenate([obj.faces + s for (obj, _), s in zip(parts, starts)])
        per_vertex = lambda f: np.concatenate([np.full(len(v), f(p), np.float32) for v, (_, p) in zip(vertices, parts)])  # noqa: E731
        textured = kind != "colour"
        name = f"objects_{kind}"
        mesh = mi.Mesh(name, vertex_count=int(starts[-1]), face_count=len(faces), has_vertex_normals=True,
                       has_vertex_texcoords=textured)
        params = mi.traverse(mesh)
        params["vertex_positions"] = _buffer(params, "vertex_positions", np.concatenate(vertices).astype(np.float32).ravel())
        params["vertex_normals"] = _buffer(params, "vertex_normals", np.concatenate(normals).astype(np.float32).ravel())
        params["faces"] = _buffer(params, "faces", faces.astype(np.uint32).ravel())
        if kind == "atlas":
            uv = np.concatenate([atlas.uv(obj.obj_id, obj.uv) for obj, _ in parts])
            base = {"type": "bitmap", "bitmap": srgb_bitmap(atlas.image), "raw": False, "wrap_mode": "clamp"}
        elif textured:
            uv = parts[0][0].uv.astype(np.float32).copy()
            uv = np.concatenate([uv] * len(parts))
            uv[:, 1] = 1.0 - uv[:, 1]  # image rows run down, OBJ's v runs up
            base = {"type": "bitmap", "bitmap": srgb_bitmap(parts[0][0].texture), "raw": False}
        if textured:
            params["vertex_texcoords"] = _buffer(params, "vertex_texcoords", uv.ravel())
        params.update()
        attributes = {"vertex_roughness": per_vertex(lambda p: p.roughness),
                      "vertex_specular": per_vertex(lambda p: p.specular)}
        if not textured:
            # BlenderProc's grey is a linear base colour, vertex colours are sRGB bytes.
            colours = [linear_from_srgb(obj.vertex_colors) if obj.vertex_colors is not None
                       else np.full((len(v), 3), p.grey, np.float32)
                       for v, (obj, p) in zip(vertices, parts)]
            attributes["vertex_color"] = np.concatenate(colours)
            base = {"type": "mesh_attribute", "name": "vertex_color"}
        for key, values in attributes.items():
            flat = np.ascontiguousarray(values, np.float32).ravel()
            mesh.add_attribute(key, 1 if values.ndim == 1 else values.shape[1], device_array(mi.Float, flat))
        mesh.set_bsdf(mi.load_dict(_object_bsdf(base)))
        meshes[name] = mesh
    return meshes


def _bitmap(data: np.ndarray, repeat: tuple[float, float], raw: bool) -> dict:
    """A tiled bitmap texture: raw data (roughness, normals, ...), or sRGB colour (raw=False)."""
    import mitsuba as mi

    # Image row 0 at the plane's local +y: the v flip puts the image upright on the walls and
    # unmirrored on the floor, and makes OpenGL normal maps' y the shading frame's t.
    to_uv = mi.ScalarTransform4f().translate([0.0, 1.0, 0.0]) @ mi.ScalarTransform4f().scale([repeat[0], -repeat[1], 1.0])
    bitmap = mi.Bitmap(np.ascontiguousarray(data, np.float32)) if raw else srgb_bitmap(data)
    return {"type": "bitmap", "bitmap": bitmap, "raw": raw, "filter_type": "bilinear", "to_uv": to_uv}


def plane_bsdf(material: RoomMaterial, repeat: tuple[float, float]) -> dict:
    """The Mitsuba BSDF of a room plane: a principled BSDF with the material's colour,
    roughness and metalness maps, inside a normalmap BSDF when it has a normal map; each map
    repeats repeat = (along local x, along local y) times over the plane."""
    bsdf = {"type": "principled", "specular": float(material.specular),
            "base_color": _bitmap(material.color, repeat, raw=False),
            "roughness": _bitmap(material.roughness[..., None], repeat, raw=True)}
    if material.metallic is not None:
        bsdf["metallic"] = _bitmap(material.metallic[..., None], repeat, raw=True)
    if material.normal is not None:
        bsdf = {"type": "normalmap", "normalmap": _bitmap(material.normal, repeat, raw=True), "bsdf": bsdf}
    return {"type": "twosided", "material": bsdf}


def _rectangle(to_world: np.ndarray, bsdf=None, radiance=None) -> dict:
    """A rectangle placed by to_world (metres), with a BSDF or emitting `radiance`."""
    import mitsuba as mi

    shape = {"type": "rectangle", "to_world": mi.ScalarTransform4f(to_world.tolist())}
    if radiance is not None:
        shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": [float(x) for x in radiance]}}
    else:
        shape["bsdf"] = bsdf
    return shape


def room_shapes(half: float, height: float, materials: list[RoomMaterial], ceiling_radiance) -> dict:
    """Floor and four walls (with their materials) and the emissive ceiling, in metres. Planes
    that share a material and a tiling share one loaded BSDF (one copy of its maps)."""
    import mitsuba as mi

    loaded = {}

    def bsdf(material: RoomMaterial, size_mm: tuple[float, float]):
        repeat = (size_mm[0] / material.tile_mm, size_mm[1] / material.tile_mm)
        key = (id(material), repeat)
        if key not in loaded:
            loaded[key] = mi.load_dict(plane_bsdf(material, repeat))
        return loaded[key]

    h, z = half * M, height * M
    shapes = {}
    floor = np.diag([h, h, 1.0, 1.0])
    shapes["room_floor"] = _rectangle(floor, bsdf(materials[0], (2 * half, 2 * half)))
    # Walls face the room's centre: a rectangle's normal is its local +z.
    for k, (axis, sign) in enumerate(((0, 1), (0, -1), (1, 1), (1, -1))):
        T = np.eye(4)
        normal = np.zeros(3)
        normal[axis] = -sign
        up = np.array([0.0, 0.0, 1.0])
        side = np.cross(up, normal)
        T[:3, 0], T[:3, 1], T[:3, 2] = side * h, up * z / 2, normal
        T[:3, 3] = -normal * h + up * z / 2
        shapes[f"room_wall{k}"] = _rectangle(T, bsdf(materials[1 + k], (2 * half, height)))
    ceiling = np.diag([h, -h, -1.0, 1.0])
    ceiling[2, 3] = z
    shapes["room_ceiling"] = _rectangle(ceiling, radiance=ceiling_radiance)
    return shapes


def build_scene(layout, objset, cameras, camera: Camera, recipe: dict, variant: str | None = None,
                atlas: TextureAtlas | None = None):
    """The Mitsuba scene of a composed layout, with one sensor per camera (R_w2c, t_w2c) of
    `camera`'s intrinsics and image size.
    atlas: `texture_atlas` of the whole object set (built here from the set when None)."""
    require_path_tracer(set_variant(variant))  # a worker whose llvm backend failed falls back to scalar
    import mitsuba as mi

    if atlas is None:
        atlas = texture_atlas(list(objset.objects.values()))
    spp = int(recipe["render"]["spp"])
    scene = {"type": "scene", "integrator": {"type": "path", "max_depth": int(recipe["render"]["max_depth"])}}
    for i, (R_w2c, t_w2c) in enumerate(cameras):
        scene[f"sensor_{i:03d}"] = sensor_dict(R_w2c, t_w2c, camera.K, camera.width, camera.height, spp)
    scene.update(room_shapes(layout.room_half, layout.room_height, layout.materials, layout.ceiling_radiance))
    scene["point_light"] = {"type": "point", "position": [float(x) for x in layout.light_position * M],
                            "intensity": {"type": "rgb", "value": [float(x) for x in layout.light_intensity]}}
    scene.update(object_meshes(layout, objset, atlas))
    return mi.load_dict(scene)
