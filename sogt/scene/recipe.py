"""Render recipes: the scene presets in scenes/*.toml, with their defaults and checks."""

from __future__ import annotations

import copy
import tomllib
from importlib import resources
from pathlib import Path

from ..errors import SogtError


def presets_dir() -> Path:
    """The folder of the preset recipes: the package sogt.scenes, which is the repository's
    scenes/ in an editable install and ships inside the wheel; a checkout run without
    installing (./cli.py) finds scenes/ beside sogt/."""
    try:
        return Path(str(resources.files("sogt.scenes")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "scenes"


def recipe_path(name_or_path: str) -> Path:
    """A recipe file: a path, or the name of a preset in scenes/ (bop, lm_upright)."""
    path = Path(name_or_path)
    if path.suffix == ".toml" and path.is_file():
        return path
    candidate = presets_dir() / f"{name_or_path}.toml"
    if candidate.is_file():
        return candidate
    known = sorted(p.stem for p in presets_dir().glob("*.toml"))
    raise SogtError(f"unknown recipe '{name_or_path}' (presets: {', '.join(known)}, or a .toml file)")


# Keys added after the first recipes: a recipe without them gets these (BlenderProc's values).
DEFAULTS = {
    "objects": {"grey": [0.1, 0.9]},
    "room": {"tile_size": [500.0, 2000.0], "same_material": True},
    "lights": {"point_color": [0.5, 1.0]},
}


def load_recipe(name_or_path: str = "bop", overrides: dict | None = None) -> dict:
    """The recipe as a nested dict, with `overrides` ({"render.spp": 16, ...}) applied."""
    path = recipe_path(name_or_path)
    try:
        recipe = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SogtError(f"malformed recipe {path}: {exc}") from None
    recipe = copy.deepcopy(recipe)
    for section, values in DEFAULTS.items():  # keys that recipes written before them lack
        for key, value in values.items():
            recipe.setdefault(section, {}).setdefault(key, copy.deepcopy(value))
    for key, value in (overrides or {}).items():
        section, _, field = key.partition(".")
        recipe.setdefault(section, {})[field] = value
    _check(recipe, path)
    return recipe


# Ranges [a, b] (a <= b) and numbers a recipe may hold: (section, key, least, most, whole).
# `least` is inclusive except where the name says positive (then 0 is refused too).
_RANGES = (
    ("objects", "targets", 1, None, True), ("objects", "distractors", 0, None, True),
    ("objects", "distractor_diameter", "positive", None, False),
    ("objects", "roughness", 0.0, 1.0, False), ("objects", "specular", 0.0, 1.0, False),
    ("objects", "grey", 0.0, 1.0, False), ("room", "tile_size", "positive", None, False),
    ("lights", "point_color", 0.0, None, False),
    ("physics", "drop_area", None, None, False), ("physics", "drop_height", 0.0, None, False),
    ("lights", "ceiling_strength", 0.0, None, False), ("lights", "ceiling_color", 0.0, None, False),
    ("lights", "point_strength", 0.0, None, False), ("lights", "point_shell", "positive", None, False),
    ("lights", "point_elevation", -90.0, 90.0, False),
    ("cameras", "elevation", -90.0, 90.0, False), ("cameras", "inplane", None, None, False),
)
_NUMBERS = (
    ("physics", "max_seconds", "positive", False), ("physics", "settle_speed", "positive", False),
    ("room", "half_size", "positive", False), ("room", "height", "positive", False),
    ("cameras", "per_scene", 1, True), ("cameras", "poi_objects", 1, True),
    ("cameras", "min_obstacle_distance", 0.0, False), ("cameras", "min_visible_targets", 0, True),
    ("render", "spp", 1, True), ("render", "crop_spp", 0, True), ("render", "guide_spp", 0, True),
)
# Open Image Denoise's quality modes, and where a render's crop_spp goes (render.sampling).
DENOISE_QUALITIES = ("high", "balanced", "fast")
CROP_REGIONS = ("crops", "objects")


def _number(value, whole: bool) -> bool:
    """Whether value is a number (an int with `whole`): TOML's bools and NaN are not."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return isinstance(value, int) if whole else value == value  # no NaN


def _at_least(value, least) -> bool:
    return least is None or (value > 0 if least == "positive" else value >= least)


def _check_ranges(recipe: dict, path: Path) -> None:
    for section, key, least, most, whole in _RANGES:
        value = recipe.get(section, {}).get(key)
        if value is None:
            continue
        if not (isinstance(value, list) and len(value) == 2 and all(_number(v, whole) for v in value)
                and value[0] <= value[1] and _at_least(value[0], least) and (most is None or value[1] <= most)):
            bounds = {None: "", "positive": ", above 0"}.get(least, f", from {least}")
            bounds += f" to {most}" if most is not None else ""
            kind = "whole numbers" if whole else "numbers"
            raise SogtError(f"recipe {path}: {section}.{key} must be a range [a, b] of {kind} with a <= b{bounds}, "
                            f"not {value!r}")
    radius = recipe["cameras"]["radius"]
    if radius != "preset" and not (isinstance(radius, list) and len(radius) == 2
                                   and all(_number(r, False) and r > 0 for r in radius) and radius[0] <= radius[1]):
        raise SogtError(f"recipe {path}: cameras.radius must be \"preset\" or a range [a, b] of mm with 0 < a <= b, "
                        f"not {radius!r}")
    for section, key, least, whole in _NUMBERS:
        value = recipe.get(section, {}).get(key)
        if value is not None and not (_number(value, whole) and _at_least(value, least)):
            kind = "a whole number" if whole else "a number"
            raise SogtError(f"recipe {path}: {section}.{key} must be {kind} {'> 0' if least == 'positive' else f'>= {least}'}, "
                            f"not {value!r}")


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
    depth = recipe["render"]["max_depth"]
    if not (_number(depth, True) and (depth >= 1 or depth == -1)):
        raise SogtError(f"recipe {path}: render.max_depth must be a whole number >= 1 (or -1: unbounded), not {depth!r}")
    for section, key in (("render", "denoise"), ("room", "same_material")):
        if not isinstance(recipe[section].get(key, False), bool):
            raise SogtError(f"recipe {path}: {section}.{key} must be true or false")
    region = recipe["render"].get("crop_region", "crops")
    if region not in CROP_REGIONS:
        raise SogtError(f"recipe {path}: render.crop_region must be one of {', '.join(CROP_REGIONS)}, not {region!r}")
    quality = recipe["render"].get("denoise_quality", "high")
    if quality not in DENOISE_QUALITIES:
        raise SogtError(f"recipe {path}: render.denoise_quality must be one of {', '.join(DENOISE_QUALITIES)}, "
                        f"not {quality!r}")
    if not isinstance(recipe["room"]["textures"], str) or not recipe["room"]["textures"]:
        raise SogtError(f"recipe {path}: room.textures must be \"procedural\" or a folder")
    _check_ranges(recipe, path)
