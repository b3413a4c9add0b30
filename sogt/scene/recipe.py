"""Render recipes: the scene presets in scenes/*.toml, and the declared schema every recipe meets."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, get_args, get_type_hints

import msgspec

from ..errors import SogtError
from ..fileio import read_text
from ..schema import Finite, Fraction, NonNegative, Positive, Record, Schema, plain, suggest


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
    if path.suffix == ".toml" and path.exists():  # a FIFO or folder is refused when read
        return path
    candidate = presets_dir() / f"{name_or_path}.toml"
    if candidate.is_file():
        return candidate
    known = sorted(p.stem for p in presets_dir().glob("*.toml"))
    raise SogtError(f"unknown recipe '{name_or_path}' (presets: {', '.join(known)}, or a .toml file)")


# Open Image Denoise's quality modes, and where a render's crop_spp goes (render.sampling).
DenoiseQuality = Literal["high", "balanced", "fast"]
CropRegion = Literal["crops", "objects"]
DENOISE_QUALITIES, CROP_REGIONS = get_args(DenoiseQuality), get_args(CropRegion)

Whole1 = Annotated[int, msgspec.Meta(ge=1, le=1 << 20)]
Whole0 = Annotated[int, msgspec.Meta(ge=0, le=1 << 20)]
Degrees = Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)]


def span(of=Finite):
    """A uniform range [a, b] of numbers of type `of`, a <= b (checked by Section)."""
    return tuple[of, of]


class Section(Record):
    """A recipe table: its keys are declared, an unknown one is refused; every range a <= b."""

    def __post_init__(self):
        for name in self.__struct_fields__:
            value = getattr(self, name)
            if isinstance(value, tuple) and len(value) == 2 and value[0] > value[1]:
                raise ValueError(f"{name} must be a range [a, b] with a <= b, not {list(value)}")


class Objects(Section):
    targets: span(Whole1)  # target objects per scene, drawn with replacement
    distractors: span(Whole0)
    roughness: span(Fraction)
    specular: span(Fraction)
    distractor_diameter: span(Positive) = (60.0, 200.0)
    distractor_gt: bool = False
    grey: span(Fraction) = (0.1, 0.9)  # BlenderProc's grey of untextured models


class Physics(Section):
    mode: Literal["drop", "upright"]
    drop_area: span() = (-200.0, 200.0)
    drop_height: span(NonNegative) = (50.0, 600.0)
    max_seconds: Positive = 4.0
    settle_speed: Positive = 0.005


class Room(Section):
    half_size: Positive
    height: Positive
    textures: Annotated[str, msgspec.Meta(min_length=1)]  # "procedural" or a folder
    tile_size: span(Positive) = (500.0, 2000.0)
    same_material: bool = True


class Lights(Section):
    ceiling_strength: span(NonNegative)
    ceiling_color: span(NonNegative)
    point_strength: span(NonNegative)
    point_shell: span(Positive)
    point_elevation: span(Degrees)
    point_color: span(NonNegative) = (0.5, 1.0)


class Cameras(Section):
    per_scene: Whole1
    radius: Literal["preset"] | span(Positive)  # mm; "preset": the object set's (BlenderProc's)
    elevation: span(Degrees)
    inplane: span()
    poi_objects: Whole1 = 10
    # BlenderProc's compute_poi: the drawn target nearest their mean; "mean": the mean itself
    poi: Literal["nearest", "mean"] = "nearest"
    min_obstacle_distance: NonNegative = 300.0
    min_visible_targets: Whole0 = 1


class Render(Section):
    spp: Whole1
    max_depth: Annotated[int, msgspec.Meta(ge=-1, le=1024)]  # -1: unbounded
    crop_spp: Whole0 = 0
    crop_region: CropRegion = "crops"
    denoise: bool = False
    denoise_quality: DenoiseQuality = "high"
    guide_spp: Whole0 = 0

    def __post_init__(self):
        super().__post_init__()
        if self.max_depth == 0:
            raise ValueError("max_depth must be >= 1 (or -1: unbounded), not 0")


class Recipe(Record):
    """A render recipe (scenes/*.toml): lengths in mm, angles in degrees, [a, b] uniform ranges.
    The defaults are those of keys added after the first recipes (BlenderProc's values)."""

    objects: Objects
    physics: Physics
    room: Room
    lights: Lights
    cameras: Cameras
    render: Render


RECIPE = Schema("recipe", Recipe)


# What Blender, BlenderProc and Mitsuba call some of the keys, for the suggestion.
OTHER_NAMES = {"samples": "spp", "sample_count": "spp", "max_bounces": "max_depth", "bounces": "max_depth",
               "use_denoising": "denoise", "denoiser": "denoise"}


def _unknown_key(recipe: dict, path: Path) -> None:
    """SogtError for the first key that Recipe does not declare, with the nearest one."""
    sections = get_type_hints(Recipe)
    for section, table in recipe.items():
        if section not in sections:
            raise SogtError(f"recipe {path}: unknown table [{section}]{suggest(section, sections)}")
        known = sections[section].__struct_fields__
        for key in table if isinstance(table, dict) else ():
            if key not in known:
                near = (f"; did you mean {OTHER_NAMES[key]}?" if OTHER_NAMES.get(key) in known
                        else suggest(key, known)).replace("mean ", f"mean {section}.")
                raise SogtError(f"recipe {path}: unknown key {section}.{key}{near}")


def load_recipe(name_or_path: str = "bop", overrides: dict | None = None) -> dict:
    """The recipe as a nested dict with every key of `Recipe` (defaults filled in), with
    `overrides` ({"render.spp": 16, ...}) applied; SogtError naming the first wrong key."""
    path = recipe_path(name_or_path)
    try:
        recipe = tomllib.loads(read_text(path, "recipe"))
    except tomllib.TOMLDecodeError as exc:
        raise SogtError(f"malformed recipe {path}: {exc}") from None
    for key, value in (overrides or {}).items():
        section, _, field = key.partition(".")
        recipe.setdefault(section, {})[field] = value
    _unknown_key(recipe, path)
    try:
        return plain(RECIPE.convert(recipe, f"recipe {path}"))
    except SogtError as exc:
        # A value given over the recipe (a command-line option) is named as such.
        for key, value in (overrides or {}).items():
            if str(exc).startswith(f"recipe {path} {key}:"):
                raise SogtError(f"{key} = {value!r}, given over recipe {path}:"
                                f"{str(exc)[len(f'recipe {path} {key}:'):]}") from None
        raise
