"""Render recipes: the scene presets in scenes/*.toml, with their defaults and checks."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

from ..errors import SogtError

# The presets live at the top of the checkout (sogt is installed editable from it).
SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"


def recipe_path(name_or_path: str) -> Path:
    """A recipe file: a path, or the name of a preset in scenes/ (bop, lm_upright)."""
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.is_file():
        return path
    candidate = SCENES_DIR / f"{name_or_path}.toml"
    if candidate.is_file():
        return candidate
    known = sorted(p.stem for p in SCENES_DIR.glob("*.toml"))
    raise SogtError(f"unknown recipe '{name_or_path}' (presets: {', '.join(known)}, or a .toml file)")


def load_recipe(name_or_path: str = "bop", overrides: dict | None = None) -> dict:
    """The recipe as a nested dict, with `overrides` ({"render.spp": 16, ...}) applied."""
    path = recipe_path(name_or_path)
    try:
        recipe = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SogtError(f"malformed recipe {path}: {exc}") from None
    recipe = copy.deepcopy(recipe)
    for key, value in (overrides or {}).items():
        section, _, field = key.partition(".")
        recipe.setdefault(section, {})[field] = value
    _check(recipe, path)
    return recipe


def _check(recipe: dict, path: Path) -> None:
    need = {
        "objects": ("targets", "distractors", "roughness", "specular"),
        "physics": ("mode",),
        "room": ("half_size", "height", "textures"),
        "lights": ("ceiling_strength", "ceiling_color", "point_strength", "point_shell", "point_elevation"),
        "cameras": ("per_scene", "radius", "elevation", "inplane"),
        "render": ("spp", "max_depth"),
    }
    for section, keys in need.items():
        for key in keys:
            if key not in recipe.get(section, {}):
                raise SogtError(f"recipe {path} lacks [{section}] {key}")
    if recipe["physics"]["mode"] not in ("drop", "upright"):
        raise SogtError(f"recipe {path}: physics.mode must be 'drop' or 'upright'")
    if not isinstance(recipe["render"].get("denoise", False), bool):
        raise SogtError(f"recipe {path}: render.denoise must be true or false")
    if int(recipe["cameras"]["per_scene"]) < 1:
        raise SogtError(f"recipe {path}: cameras.per_scene must be at least 1")
