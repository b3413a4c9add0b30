"""Scene composition: which objects, where they rest, their materials, the room and lights.

The geometry (objects, resting poses, and after them the cameras) is drawn from one numpy
Generator seeded by (seed, drop index), so a drop's layout never depends on which worker or
machine renders it. The look (room materials, object roughness, specular and grey, lights)
comes from a child stream spawned from it, so no material choice can move a pose: masks,
depth, P and Q are the same bytes whatever the textures. World frame: z up, floor at z = 0, mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..catalog.mesh import ObjectModel
from ..catalog.objectset import ObjectSet
from .distractors import DISTRACTOR_ID_BASE, DistractorPool, distractor_pool
from .physics import drop, upright
from .material import RoomMaterial
from .material_folder import MaterialLibrary, load_material
from .procedural import procedural_material


@dataclass
class Placement:
    """One object in the scene: key (obj_id, or a distractor id), model-to-world R (3, 3),
    t (3,) mm, and its material variation; grey: the base colour of a model with neither
    texture nor vertex colours."""

    key: int
    R: np.ndarray
    t: np.ndarray
    roughness: float
    specular: float
    is_target: bool
    grey: float = 0.6


@dataclass
class SceneLayout:
    """A composed scene: placements, the extra meshes they use (distractors), the room's
    materials (floor, then the four walls), the ceiling's radiance and the point light.
    Placements from the object set are the targets (cameras look at them)."""

    placements: list[Placement]
    distractors: dict[int, ObjectModel]
    room_half: float
    room_height: float
    materials: list[RoomMaterial]
    ceiling_radiance: np.ndarray
    light_position: np.ndarray
    light_intensity: np.ndarray
    physics_seconds: float = 0.0
    extras: dict = field(default_factory=dict)
    distractor_gt: bool = False  # distractors get GT like the targets

    def has_gt(self, placement: "Placement") -> bool:
        return placement.is_target or self.distractor_gt

    def model(self, objset: ObjectSet, key: int) -> ObjectModel:
        return self.distractors[key] if key in self.distractors else objset[key]

    @property
    def targets(self) -> list[Placement]:
        return [p for p in self.placements if p.is_target]


def _range(rng, pair) -> float:
    return float(rng.uniform(float(pair[0]), float(pair[1])))


def distractors_have_gt(recipe: dict) -> bool:
    """Whether the recipe gives distractors GT (`objects.distractor_gt`, off by default)."""
    return recipe["objects"]["distractor_gt"]


def draw_objects(recipe: dict, objset: ObjectSet, rng: np.random.Generator,
                 pool: DistractorPool | None = None) -> tuple[list[int], list[tuple]]:
    """The first draws of a drop: its target obj_ids and its distractors as (random_urdfs
    index, diameter mm, RGB colour), in draw order. pool: the checked distractor pool
    (default: pybullet_data's, checked when first needed).

    With `objects.distractor_gt`, a distractor's size and colour follow from its index alone
    (the same draws are still taken), so that each distractor obj_id names one mesh in models/.
    """
    obj_cfg = recipe["objects"]
    n_targets = int(rng.integers(int(obj_cfg["targets"][0]), int(obj_cfg["targets"][1]) + 1))
    keys = [int(k) for k in rng.choice(objset.obj_ids, size=n_targets, replace=True)]
    n_distractors = int(rng.integers(int(obj_cfg["distractors"][0]), int(obj_cfg["distractors"][1]) + 1))
    sizes = obj_cfg["distractor_diameter"]
    if n_distractors and pool is None:
        pool = distractor_pool()
    specs = []
    for _ in range(n_distractors):
        index, diameter, colour = pool.draw(rng), _range(rng, sizes), rng.uniform(0.1, 0.9, 3)
        if distractors_have_gt(recipe):
            own = np.random.default_rng([DISTRACTOR_ID_BASE, index])
            diameter, colour = _range(own, sizes), own.uniform(0.1, 0.9, 3)
        specs.append((index, diameter, colour))
    return keys, specs


def run_distractors(recipe: dict, objset: ObjectSet, seed: int, drops, pool: DistractorPool | None = None
                    ) -> dict[int, ObjectModel]:
    """Every distractor that drops (seeded by (seed, g)) place, by obj_id: the models a run
    with `objects.distractor_gt` lists in models/."""
    pool = pool or distractor_pool()
    found: dict[int, tuple] = {}
    for g in drops:
        for spec in draw_objects(recipe, objset, np.random.default_rng([seed, g]), pool)[1]:
            found.setdefault(spec[0], spec)
    return {DISTRACTOR_ID_BASE + i: pool.load(*found[i]) for i in sorted(found)}


def room_materials(room: dict, rng: np.random.Generator, library: MaterialLibrary | None = None) -> list[RoomMaterial]:
    """The five room planes' materials (floor, then the walls): procedural ones, or drawn from
    `library` (the folder of `room.textures`) and tiled every `room.tile_size` mm. One
    material for all planes with `room.same_material`, as BlenderProc's bop_challenge scripts."""
    def one() -> RoomMaterial:
        if library is None:
            return procedural_material(rng)
        files = library.draw(rng)
        return load_material(files, _range(rng, room["tile_size"]))

    if room["same_material"]:
        return [one()] * 5
    return [one() for _ in range(5)]


def compose_scene(recipe: dict, objset: ObjectSet, rng: np.random.Generator,
                  pool: DistractorPool | None = None, library: MaterialLibrary | None = None) -> SceneLayout:
    """Draw a scene from the recipe: targets, distractors, resting poses, room and lights.
    Distractors get GT (they count as targets) only with `objects.distractor_gt`.
    pool: as for `draw_objects`; library: the room's material folder (None: procedural).
    rng then goes on to the cameras; the look is drawn from rng.spawn(1)[0]."""
    obj_cfg, phys, room, lights = recipe["objects"], recipe["physics"], recipe["room"], recipe["lights"]
    look = rng.spawn(1)[0]
    keys, specs = draw_objects(recipe, objset, rng, pool)
    distractors = {}
    for spec in specs:
        model = (pool or distractor_pool()).load(*spec)
        distractors[model.obj_id] = model
        keys.append(model.obj_id)
    models = [distractors[k] if k in distractors else objset[k] for k in keys]
    area = tuple(phys["drop_area"])
    seconds = 0.0
    if phys["mode"] == "drop":
        poses, seconds = drop(models, rng, area, tuple(phys["drop_height"]),
                              float(room["half_size"]), float(phys["max_seconds"]),
                              float(phys["settle_speed"]))
    else:
        poses = upright(models, rng, area)
    placements = [
        Placement(k, R, t, _range(look, obj_cfg["roughness"]), _range(look, obj_cfg["specular"]),
                  k not in distractors, _range(look, obj_cfg["grey"]))
        for k, (R, t) in zip(keys, poses)
    ]
    materials = room_materials(room, look, library)
    strength = _range(look, lights["ceiling_strength"])
    colour = look.uniform(float(lights["ceiling_color"][0]), float(lights["ceiling_color"][1]), 3)
    radius = _range(look, lights["point_shell"])
    elev, azim = np.radians(_range(look, lights["point_elevation"])), look.uniform(0, 2 * np.pi)
    light = radius * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    light[2] = min(light[2], float(room["height"]) - 100.0)
    intensity = _range(look, lights["point_strength"]) * look.uniform(*lights["point_color"], 3)
    return SceneLayout(placements, distractors, float(room["half_size"]), float(room["height"]), materials,
                       strength * colour, light, intensity, seconds,
                       distractor_gt=distractors_have_gt(recipe))
