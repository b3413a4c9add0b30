"""scene.material_folder: ambientCG/cc_textures folders and plain image folders, their maps and
fallbacks, the digest that names a folder's content, and unreadable files."""

import shutil

import imageio.v3 as iio
import numpy as np
import pytest

from sogt.errors import SogtError
from sogt.scene.material import normal_map
from sogt.scene.material_folder import (DISPLACEMENT_BUMP, MAX_TEXELS, load_material, material_library,
                                        read_map)
from sogt.testing import make_material_folder


def test_ambientcg_folder_maps_and_fallbacks(tmp_path):
    root = make_material_folder(tmp_path / "cc", {
        "Wood001": ("Color", "Roughness", "NormalGL", "NormalDX"),  # GL wins over DX
        "Tiles002": ("Color", "Roughness", "NormalDX", "Metalness"),
        "Rock003": ("Color", "Displacement"),  # no roughness; normals from the displacement
        "Paper004": ("Color",),
    })
    (root / "Wood001" / "Wood001.png").write_bytes((root / "Wood001" / "Wood001_2K-PNG_Color.png").read_bytes())
    lib = material_library(root)
    assert lib.pbr and [m.name for m in lib.materials] == [
        "Paper004/Paper004_2K-PNG", "Rock003/Rock003_2K-PNG", "Tiles002/Tiles002_2K-PNG", "Wood001/Wood001_2K-PNG"]
    paper, rock, tiles, wood = (load_material(m, 1000.0) for m in lib.materials)
    assert wood.normal is not None and tiles.normal is not None and paper.normal is None
    # NormalDX is flipped to OpenGL: the same dome gives the same map either way.
    assert np.allclose(wood.normal, tiles.normal, atol=1.5 / 255)
    assert rock.normal is not None and np.allclose(rock.roughness, 0.5)
    assert tiles.metallic is not None and wood.metallic is None
    assert wood.color.shape == (32, 32, 3) and wood.tile_mm == 1000.0
    message = lib.warning()
    assert message.count("\n") == 0
    assert "2 without a roughness map (roughness 0.5): Paper004/Paper004_2K-PNG, Rock003/Rock003_2K-PNG" in message
    assert "1 without a normal map (flat): Paper004/Paper004_2K-PNG" in message


def test_plain_image_folder_and_broken_files(tmp_path):
    iio.imwrite(tmp_path / "a.png", np.full((8, 8, 3), 200, np.uint8))
    iio.imwrite(tmp_path / "b.jpg", np.full((8, 8), 90, np.uint8))
    lib = material_library(tmp_path)
    assert not lib.pbr and lib.warning() is None and len(lib.materials) == 2
    grey = load_material(lib.materials[1], 700.0)
    assert grey.color.shape == (8, 8, 3) and np.allclose(grey.color, 90 / 255, atol=2 / 255)
    (tmp_path / "c.png").write_bytes(b"\x89PNG broken")
    with pytest.raises(SogtError, match="cannot read texture .*c.png"):
        material_library(tmp_path)


def test_large_and_16_bit_maps_are_read_and_shrunk(tmp_path):
    iio.imwrite(tmp_path / "M_Color.png", np.zeros((2048, 2048, 3), np.uint8))
    ramp = np.linspace(0, 65535, 2048).round().astype(np.uint16)[None].repeat(64, 0)
    iio.imwrite(tmp_path / "M_Displacement.png", ramp)
    m = load_material(material_library(tmp_path).materials[0], 1000.0)
    assert m.color.shape == (1024, 1024, 3)
    assert m.normal.shape == (32, 1024, 3)
    # 16 bits survive: the halved ramp has 1024 distinct levels (8 bits would give 256).
    height = read_map(tmp_path / "M_Displacement.png", 1)[..., 0]
    assert len(np.unique(height[0])) == 1024
    assert np.allclose(height[0], ramp[0].reshape(-1, 2).mean(axis=1) / 65535, atol=1e-6)


def test_missing_and_empty_folders_are_refused(tmp_path):
    with pytest.raises(SogtError, match="texture folder not found: .*nowhere"):
        material_library(tmp_path / "nowhere")
    (tmp_path / "notes.txt").write_text("no images here")
    with pytest.raises(SogtError, match="no .png/.jpg textures in"):
        material_library(tmp_path)


def test_the_digest_follows_the_content_not_the_place(tmp_path):
    root = make_material_folder(tmp_path / "cc", {"A": ("Color", "Roughness"), "B": ("Color",)})
    digest = material_library(root).digest
    moved = tmp_path / "elsewhere"
    shutil.copytree(root, moved)
    assert material_library(moved).digest == digest
    (moved / "B" / "B_2K-PNG_Color.png").rename(moved / "B" / "C_2K-PNG_Color.png")
    renamed = material_library(moved).digest
    assert renamed != digest
    iio.imwrite(moved / "A" / "A_2K-PNG_Roughness.png", np.full((32, 32), 7, np.uint8))
    assert material_library(moved).digest not in (digest, renamed)
    # A file that no material uses is not part of it.
    iio.imwrite(root / "A" / "A_2K-PNG_Preview.png", np.zeros((4, 4), np.uint8))
    assert material_library(root).digest == digest


def test_a_dx_normal_map_is_flipped_and_a_displacement_map_derives_one(tmp_path):
    """By hand: the DirectX map's green becomes 1 - green; a displacement map's normals are
    normal_map of its heights at DISPLACEMENT_BUMP texels per unit on a 1024 map."""
    dx = np.zeros((4, 4, 3), np.uint8)
    dx[...] = (100, 50, 200)
    iio.imwrite(tmp_path / "M_Color.png", np.full((4, 4, 3), 128, np.uint8))
    iio.imwrite(tmp_path / "M_NormalDX.png", dx)
    heights = (np.arange(16).reshape(4, 4) * 10).astype(np.uint8)
    iio.imwrite(tmp_path / "N_Color.png", np.full((4, 4, 3), 128, np.uint8))
    iio.imwrite(tmp_path / "N_Displacement.png", heights)
    m, n = (load_material(f, 500.0) for f in material_library(tmp_path).materials)
    np.testing.assert_allclose(m.normal[0, 0], [100 / 255, 1 - 50 / 255, 200 / 255], atol=1e-6)
    np.testing.assert_allclose(n.normal, normal_map(heights / 255, DISPLACEMENT_BUMP * 4 / MAX_TEXELS), atol=1e-6)
    assert m.tile_mm == 500.0 and n.metallic is None


def test_the_warning_names_three_and_counts_the_rest(tmp_path):
    root = make_material_folder(tmp_path / "cc", {f"M{k}": ("Color", "NormalGL") for k in range(5)})
    message = material_library(root).warning()
    assert message == (f"materials in {root}: 5 without a roughness map (roughness 0.5): "
                       "M0/M0_2K-PNG, M1/M1_2K-PNG, M2/M2_2K-PNG and 2 more")


def test_draw_is_uniform_over_the_sorted_materials(tmp_path):
    root = make_material_folder(tmp_path / "cc", {name: ("Color",) for name in ("c", "a", "b")})
    lib = material_library(root)
    assert [m.name for m in lib.materials] == ["a/a_2K-PNG", "b/b_2K-PNG", "c/c_2K-PNG"]
    for seed in range(5):
        assert lib.draw(np.random.default_rng(seed)) == lib.materials[int(np.random.default_rng(seed).integers(3))]


def test_an_unchecked_broken_file_fails_when_its_material_loads(tmp_path):
    iio.imwrite(tmp_path / "good.png", np.full((4, 4, 3), 10, np.uint8))
    (tmp_path / "bad.png").write_bytes(b"\x89PNG broken")
    lib = material_library(tmp_path, check=False)
    bad = next(m for m in lib.materials if m.name == "bad.png")
    with pytest.raises(SogtError, match="cannot read texture .*bad.png"):
        load_material(bad, 1000.0)


def test_read_map_channels(tmp_path):
    iio.imwrite(tmp_path / "grey.png", np.full((3, 5), 51, np.uint8))
    iio.imwrite(tmp_path / "rgba.png", np.tile(np.array([255, 0, 0, 255], np.uint8), (2, 2, 1)))
    grey = read_map(tmp_path / "grey.png", 3)
    assert grey.shape == (3, 5, 3) and grey.dtype == np.float32
    np.testing.assert_allclose(grey, 0.2, atol=1e-7)
    # One channel of a colour image is its luminance (ITU-R 601-2, as Pillow's "L").
    np.testing.assert_allclose(read_map(tmp_path / "rgba.png", 1)[..., 0], 76 / 255, atol=1e-7)
