"""scene.procedural: each family is seeded, in range and tileable; the noise has the 1/f
spectrum it claims; the materials are the same bytes under another CPU's numpy loops."""

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, another_cpu
from sogt.scene.procedural import FAMILIES, GENERATORS, procedural_material, spectral_noise


@pytest.mark.parametrize("family", FAMILIES)
def test_procedural_family_is_seeded_tileable_and_in_range(family):
    make = GENERATORS[family]
    color, roughness, height, metallic, tile_mm, bump = make(np.random.default_rng([4, 2]))
    again = make(np.random.default_rng([4, 2]))
    other = make(np.random.default_rng([4, 3]))
    assert np.array_equal(color, again[0]) and np.array_equal(height, again[2])
    assert not np.array_equal(color, other[0])
    assert color.shape[2] == 3 and color.min() >= 0 and color.max() <= 1
    assert roughness.min() >= 0 and roughness.max() <= 1 and 50 <= tile_mm <= 3000 and bump > 0
    assert metallic is None or metallic.shape == roughness.shape
    # Tileable: the seam (last row to first, last column to first) steps on average no more
    # than the most-stepping line between neighbours inside the tile (a plank joint or a grout
    # line may be that line); a map that does not tile steps more at its seam than anywhere.
    for field in (color, roughness, height):
        f = np.atleast_3d(field)
        for axis in (0, 1):
            lines = np.abs(np.diff(f, axis=axis)).mean(axis=(1 - axis, 2))
            seam = np.abs(np.take(f, 0, axis) - np.take(f, -1, axis)).mean()
            assert seam <= 1.05 * lines.max() + 1e-9, (family, axis, seam, lines.max())


def test_procedural_materials_cover_every_family():
    # The family is the first draw: small maps name the same families, faster.
    names = {procedural_material(np.random.default_rng([0, k]), size=16).name for k in range(40)}
    assert names == {f"procedural:{f}" for f in FAMILIES}


@pytest.mark.parametrize("beta_halves, stretch", [(0, 1.0), (3, 1.0), (5, 3.0), (2, 60.0)])
def test_spectral_noise_is_white_noise_shaped_by_f_to_the_minus_beta(beta_halves, stretch):
    """The field is an affine map of the generator's first white noise, so away from f = 0 its
    spectrum over the noise's is c f^(-beta_halves / 2), with fx scaled by stretch."""
    size = 32
    field = spectral_noise(np.random.default_rng(3), size, beta_halves, stretch)
    assert field.shape == (size, size) and field.min() == 0.0 and field.max() == 1.0
    white = np.random.default_rng(3).standard_normal((size, size))
    fx = np.fft.fftfreq(size)[None, :] * stretch
    fy = np.fft.fftfreq(size)[:, None]
    f = np.sqrt(fx * fx + fy * fy)
    ratio = np.fft.fft2(field) / np.fft.fft2(white)
    scaled = (ratio * f ** (beta_halves / 2))[f > 0]
    np.testing.assert_allclose(scaled, scaled[0], rtol=1e-6)


def test_stretched_noise_varies_less_along_the_rows():
    grain = spectral_noise(np.random.default_rng(0), 64, 3, stretch=16.0)
    along, across = np.abs(np.diff(grain, axis=1)).mean(), np.abs(np.diff(grain, axis=0)).mean()
    assert along < across / 4


@pytest.mark.parametrize("family", FAMILIES)
def test_a_material_holds_float32_maps_of_its_family(family):
    m = procedural_material(np.random.default_rng(1), size=16, family=family)
    assert m.name == f"procedural:{family}" and m.specular == 0.5
    assert m.color.dtype == m.roughness.dtype == m.normal.dtype == np.float32
    assert m.color.shape == (16, 16, 3) and m.roughness.shape == (16, 16) and m.normal.shape == (16, 16, 3)
    assert all(a.flags["C_CONTIGUOUS"] for a in (m.color, m.roughness, m.normal))
    n = m.normal * 2 - 1  # OpenGL normals pointing out of the plane, unit length
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-5)
    assert (n[..., 2] > 0).all()
    assert (m.metallic is not None) == (family == "metal")
    again = procedural_material(np.random.default_rng(1), size=16, family=family)
    assert np.array_equal(m.color, again.color) and np.array_equal(m.normal, again.normal)
    assert m.tile_mm == again.tile_mm


def _digest(size: int = 24) -> str:
    sha = hashlib.sha256()
    for k, family in enumerate(FAMILIES):
        m = procedural_material(np.random.default_rng([5, k]), size=size, family=family)
        for a in (m.color, m.roughness, m.normal, m.metallic):
            if a is not None:
                sha.update(a.tobytes())
        sha.update(repr(m.tile_mm).encode())
    return sha.hexdigest()


def test_the_same_bytes_under_another_cpu_s_numpy_loops():
    code = "import sys; sys.path[:0] = sys.argv[1:]; import test_procedural as t; print(t._digest())"
    env = {**os.environ, **another_cpu()}
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT), str(ROOT / "tests"), str(ROOT / "tests" / "scene")],
                          env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == _digest()
