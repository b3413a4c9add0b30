"""scene.material: normal maps from heights, and that each map of a RoomMaterial reaches
Mitsuba's BSDF (a lit plane rendered and measured); in a render, materials change the RGB only.
The procedural families and material folders have their own files."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sogt.camera import Camera
from sogt.errors import SogtError, SogtWarning
from sogt.scene.material import RoomMaterial, normal_map
from sogt.testing import dome_height, make_material_folder, render_shapes


def test_normal_map_of_ramps_follows_opengl():
    """h rising along the columns tilts the normal to -x; rising down the rows (towards -y in
    OpenGL's y-up convention) tilts it to +y; the encoding is (n + 1) / 2 of unit vectors."""
    size, bump = 16, 8.0
    ramp = np.tile(np.arange(size) / size, (size, 1))
    for height, expected in ((ramp, (-0.5, 0.0, 1.0)), (ramp.T, (0.0, 0.5, 1.0))):
        n = normal_map(height, bump)[2:-2, 2:-2] * 2 - 1  # away from the wrap-around seam
        want = np.array(expected) / np.linalg.norm(expected)
        assert np.allclose(n, want, atol=1e-6)


# --- each map reaches the BSDF: a 1 x 1 m plane seen from 1 m above, straight down ---------

RES = 48
K_PLANE = np.array([[RES, 0, (RES - 1) / 2], [0, RES, (RES - 1) / 2], [0, 0, 1]])  # the 1 m plane fills the view


def render_plane(material: RoomMaterial, emitter: dict, spp: int = 64) -> np.ndarray:
    """(RES, RES, 3) linear RGB; image column grows with world x, row 0 is at world +y."""
    import mitsuba as mi

    from sogt.render.rgb import plane_bsdf
    from sogt.render.variant import set_variant

    set_variant(None)
    R_w2c = Rotation.from_euler("x", 180, degrees=True).as_matrix().T  # OpenCV camera looking down
    t_w2c = -R_w2c @ np.array([0.0, 0.0, 1000.0])
    plane = {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([0.5, 0.5, 1.0]),
             "bsdf": plane_bsdf(material, (1.0, 1.0))}
    return render_shapes({"plane": plane}, {"light": emitter}, (R_w2c, t_w2c), Camera(K_PLANE, RES, RES), spp)


def plain(size=64, **changes) -> RoomMaterial:
    fields = dict(name="test", color=np.full((size, size, 3), 0.5, np.float32),
                  roughness=np.full((size, size), 1.0, np.float32), normal=None, metallic=None,
                  tile_mm=1000.0, specular=0.0)
    return RoomMaterial(**{**fields, **changes})


def sun(direction) -> dict:
    return {"type": "directional", "direction": list(map(float, direction)), "irradiance": {"type": "rgb", "value": 3.0}}


def halves(img: np.ndarray, towards: tuple[int, int]) -> float:
    """Mean brightness of the image half towards image right (1, 0) or top (0, 1), over the other."""
    img, half = img.mean(axis=2), img.shape[0] // 2
    a, b = (img[:, half:], img[:, :half]) if towards == (1, 0) else (img[:half], img[half:])
    return a.mean() / b.mean()


def test_normal_map_shades_a_dome_towards_the_light():
    """A dome in the normal map is brighter on the side facing a grazing sun, along x and
    along y; a flat plane is even. A flipped y convention makes the dome a dent along y."""
    bumped = plain(normal=normal_map(dome_height(64), 24.0))
    for towards in ((1, 0), (0, 1)):
        light = sun([-towards[0], -towards[1], -0.6])  # shines from +x, or from +y
        assert abs(halves(render_plane(plain(), light), towards) - 1.0) < 0.03
        assert halves(render_plane(bumped, light), towards) > 1.15, towards


def test_walls_are_upright_and_their_normal_maps_face_the_room():
    """A wall of room_shapes seen from the room's centre: the map's top row at the top of the
    wall, and a dome in its normal map brighter on the side a grazing sun comes from,
    sideways and from above (the walls' tangent frames are rotated against the floor's)."""
    from sogt.render.rgb import room_shapes
    from sogt.render.variant import set_variant

    set_variant(None)
    color = np.full((64, 64, 3), 0.5, np.float32)
    color[:8] = [0.9, 0.05, 0.05]  # a red band along the map's top rows
    flat = plain(color=color)
    bumped = plain(normal=normal_map(dome_height(64), 24.0))
    # Room 1 x 1 m, 1 m high, tile 1 m: wall0 at x = +0.5 m facing -x, one tile, dome at its centre.
    R_c2w = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: x right = -y, y down = -z, z = +x
    R_w2c = R_c2w.T
    t_w2c = -R_w2c @ np.array([0.0, 0.0, 500.0])
    K = np.array([[RES / 2, 0, (RES - 1) / 2], [0, RES / 2, (RES - 1) / 2], [0, 0, 1]])  # 90 deg: the whole wall

    def wall(material, emitter):
        shapes = room_shapes(500.0, 1000.0, [material] * 5, np.zeros(3))
        return render_shapes({"wall": shapes["room_wall0"]}, {"light": emitter}, (R_w2c, t_w2c), Camera(K, RES, RES))

    img = wall(flat, sun([1.0, 0.0, 0.0]))
    red = img[..., 0] - img[..., 1]
    assert red[: RES // 8].mean() > 0.1 and abs(red[RES // 2:].mean()) < 0.01  # the band is at the top
    # From the camera's right (world -y) and from above (+z), grazing, towards the wall (+x).
    for towards, light in (((1, 0), [0.6, 1.0, 0.0]), ((0, 1), [0.6, 0.0, -1.0])):
        assert abs(halves(wall(plain(), sun(light)), towards) - 1.0) < 0.05
        assert halves(wall(bumped, sun(light)), towards) > 1.15, towards


def test_metalness_map_turns_the_diffuse_colour_into_a_tinted_mirror():
    """Red paint against red metal under a sun from the camera's side: the dielectric scatters
    red light everywhere, the (rough) metal only near the mirror direction, tinted red."""
    red = np.zeros((8, 8, 3), np.float32)
    red[...] = [0.8, 0.1, 0.1]
    light = sun([0.4, 0.0, -1.0])
    paint = render_plane(plain(color=red, roughness=np.full((8, 8), 0.3, np.float32), specular=0.5), light)
    metal = render_plane(plain(color=red, roughness=np.full((8, 8), 0.3, np.float32), specular=0.5,
                               metallic=np.ones((8, 8), np.float32)), light)
    assert not np.allclose(paint, metal, atol=1e-3)
    # The sun travels towards +x: its mirror highlight lies towards -x (the left columns).
    far = (slice(None), slice(-6, None))
    assert metal[far].mean(axis=(0, 1)).sum() < 0.5 * paint[far].mean(axis=(0, 1)).sum()
    assert metal[..., 0].mean() > 2 * metal[..., 1].mean()  # the reflection takes the base colour


def test_roughness_map_changes_the_specular_highlight():
    light = {"type": "point", "position": [0.0, 0.0, 1.0], "intensity": {"type": "rgb", "value": 1.0}}
    shiny = render_plane(plain(roughness=np.full((8, 8), 0.05, np.float32), specular=0.5), light).mean(axis=2)
    matte = render_plane(plain(roughness=np.full((8, 8), 0.9, np.float32), specular=0.5), light).mean(axis=2)
    centre = slice(RES // 2 - 3, RES // 2 + 3)
    assert shiny[centre, centre].mean() > 3 * matte[centre, centre].mean()
    corner = slice(0, 6)  # far from the mirror direction the rough plane is the brighter one
    assert matte[corner, corner].mean() > shiny[corner, corner].mean()


def test_colour_map_is_unmirrored_on_the_plane():
    """Image row 0 lies at the plane's local +y and column 0 at -x: the top-left quadrant of
    the map is the top-left of a view from above, as the material's picture shows it."""
    color = np.full((64, 64, 3), 0.5, np.float32)
    color[:32, :32] = [0.9, 0.05, 0.05]
    img = render_plane(plain(color=color), sun([0.0, 0.0, -1.0]))
    red = img[..., 0] - img[..., 1]
    half = RES // 2
    assert red[:half, :half].mean() > 0.1 and abs(red[half:, half:].mean()) < 0.02
    assert abs(red[:half, half:].mean()) < 0.02 and abs(red[half:, :half].mean()) < 0.02


# --- in a render: materials change the RGB and nothing else ---------------------------------

def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*")
            if p.is_file() and p.name != "sogt_render.json"}


@pytest.mark.slow
def test_materials_change_only_the_rgb(tmp_path):
    """The same seed with procedural materials, an ambientCG folder (one material without a
    roughness map: one warning naming it) and a plain image folder: masks, depth, P, Q and
    every JSON are the same bytes; the images differ."""
    from conftest import render

    import imageio.v3 as iio

    folder = make_material_folder(tmp_path / "cc", {"Bricks01": ("Color", "Roughness", "NormalGL"),
                                                     "Plaster02": ("Color", "NormalDX")})
    images = tmp_path / "plain"  # no *_Color: colour images only
    images.mkdir()
    iio.imwrite(images / "stone.png", iio.imread(folder / "Bricks01" / "Bricks01_2K-PNG_Color.png"))
    runs = {"procedural": None, "cc": str(folder), "plain": str(images)}
    found = {}
    for name, textures in runs.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            render(tmp_path / f"out_{name}", n=2, textures=textures)
        ours = [str(w.message) for w in caught if issubclass(w.category, SogtWarning) and "materials in" in str(w.message)]
        assert ours == (["materials in %s: 1 without a roughness map (roughness 0.5): Plaster02/Plaster02_2K-PNG" % folder]
                        if name == "cc" else [])
        found[name] = _files(tmp_path / f"out_{name}")
    base = found["procedural"]
    rgb = {k for k in base if "/rgb/" in k or "shard-" in k}
    assert rgb and all(k.endswith(".jpg") or "shard-" in k for k in rgb)
    for name in ("cc", "plain"):
        assert found[name].keys() == base.keys()
        assert {k for k in base if found[name][k] != base[k]} == rgb, name
    # A resume with another folder is refused by content, and a moved copy of it is not.
    with pytest.raises(SogtError, match="textures: changed"):
        render(tmp_path / "out_cc", n=2, textures=str(images), resume=True)
    moved = tmp_path / "moved"
    folder.rename(moved)
    render(tmp_path / "out_cc", n=2, textures=str(moved), resume=True)
