"""scene.recipe: presets and files load into every declared key with its default, overrides
apply, and a wrong key, value or file is one SogtError naming it."""

import pytest

from sogt.errors import SogtError
from sogt.scene.recipe import Recipe, load_recipe, presets_dir, recipe_path

# Only the keys without a declared default: what a minimal recipe file must hold.
MINIMAL = """
[objects]
targets = [2, 3]
distractors = [0, 1]
roughness = [0.1, 0.2]
specular = [0.3, 0.4]
[physics]
mode = "upright"
[room]
half_size = 1500.0
height = 2000.0
textures = "procedural"
[lights]
ceiling_strength = [1.0, 1.0]
ceiling_color = [0.5, 1.0]
point_strength = [0.5, 3.0]
point_shell = [1000.0, 1200.0]
point_elevation = [10.0, 80.0]
[cameras]
per_scene = 4
radius = [400.0, 900.0]
elevation = [5.0, 89.0]
inplane = [-45.0, 45.0]
[render]
spp = 2
max_depth = 3
"""


def test_every_preset_is_found_by_name_and_loads():
    names = sorted(p.stem for p in presets_dir().glob("*.toml"))
    assert {"bop", "lm_upright"} <= set(names)
    for name in names:
        assert recipe_path(name) == presets_dir() / f"{name}.toml"
        recipe = load_recipe(name)
        assert set(recipe) == set(Recipe.__struct_fields__)
    assert load_recipe("lm_upright")["physics"]["mode"] == "upright"
    assert load_recipe("bop")["physics"]["mode"] == "drop"


def test_a_minimal_file_gets_the_declared_defaults(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(MINIMAL)
    recipe = load_recipe(str(path))
    assert recipe["physics"] == {"mode": "upright", "drop_area": [-200.0, 200.0], "drop_height": [50.0, 600.0],
                                 "max_seconds": 4.0, "settle_speed": 0.005}
    assert recipe["objects"]["distractor_gt"] is False and recipe["objects"]["grey"] == [0.1, 0.9]
    assert recipe["cameras"]["poi_objects"] == 10 and recipe["cameras"]["min_visible_targets"] == 1
    assert recipe["render"]["crop_spp"] == 0 and recipe["render"]["denoise_quality"] == "high"
    assert recipe["room"]["same_material"] is True
    # Leaving out a key without a default names it.
    path.write_text(MINIMAL.replace("spp = 2\n", ""))
    with pytest.raises(SogtError, match="spp"):
        load_recipe(str(path))


def test_overrides_replace_the_file_s_values_and_nothing_else():
    base = load_recipe("bop")
    changed = load_recipe("bop", {"render.spp": 16, "cameras.radius": [400, 900], "objects.distractor_gt": True})
    assert changed["render"]["spp"] == 16 and changed["cameras"]["radius"] == [400, 900]
    assert changed["objects"]["distractor_gt"] is True
    for section in base:
        for key in base[section]:
            if (section, key) not in {("render", "spp"), ("cameras", "radius"), ("objects", "distractor_gt")}:
                assert changed[section][key] == base[section][key], (section, key)
    assert load_recipe("bop") == base  # overrides leave the preset as it was


@pytest.mark.parametrize("key, message", [
    ("render.samples", "unknown key render.samples; did you mean render.spp?"),  # Blender's name
    ("render.max_bounces", "unknown key render.max_bounces; did you mean render.max_depth?"),
    ("cameras.per_scen", "unknown key cameras.per_scen; did you mean cameras.per_scene?"),
    ("render.zzz", "unknown key render.zzz"),
    ("rendr.spp", r"unknown table \[rendr\]; did you mean render\?"),
])
def test_an_unknown_key_is_named_with_the_nearest_known_one(key, message):
    with pytest.raises(SogtError, match=message) as exc:
        load_recipe("bop", {key: 1})
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("key, value, message", [
    ("objects.targets", [5, 2], "targets must be a range"),
    ("lights.point_elevation", [0, 120], "point_elevation"),
    ("render.max_depth", 0, "max_depth must be >= 1"),
    ("render.denoise_quality", "best", "denoise_quality"),
    ("cameras.radius", "far", "radius"),
])
def test_a_bad_value_names_its_key(key, value, message):
    with pytest.raises(SogtError, match=message):
        load_recipe("bop", {key: value})


def test_unknown_names_and_malformed_files(tmp_path):
    with pytest.raises(SogtError, match=r"unknown recipe 'nope' \(presets: .*bop.*lm_upright"):
        load_recipe("nope")
    with pytest.raises(SogtError, match="unknown recipe"):
        recipe_path(str(tmp_path / "missing.toml"))
    broken = tmp_path / "broken.toml"
    broken.write_text("[objects\ntargets = [1, 2]\n")
    with pytest.raises(SogtError, match="malformed recipe .*broken.toml"):
        load_recipe(str(broken))
