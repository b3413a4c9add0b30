"""sogt.schema: a declared record type accepts good content and refuses bad content with one
line naming the file and the field; write checks before writing, read gives back what was written."""

import msgspec
import pytest

from sogt.errors import SogtError
from sogt.schema import Id, OpenRecord, Positive, Record, Schema, numbers, plain, suggest


class Tile(Record):
    size: Positive
    ids: numbers(2, Id)
    name: str = ""


class Gt(OpenRecord):
    obj_id: Id
    t: numbers(3)


TILE = Schema("tile file", Tile)
SCENE = Schema("scene_gt.json", dict[Id, list[Gt]], ("image", "gt"))


def refusal(schema, text) -> str:
    with pytest.raises(SogtError) as err:
        schema.decode(text, "f.json")
    message = str(err.value)
    assert "\n" not in message
    return message


def test_a_good_record_decodes_typed_or_plain():
    tile = TILE.decode('{"size": 2, "ids": [3, 4]}', "f.json")
    assert tile == Tile(size=2.0, ids=[3, 4]) and isinstance(tile.size, float)
    assert TILE.decode(b'{"size": 2, "ids": [3, 4]}', "f.json", plain=True) == {"size": 2, "ids": [3, 4]}
    assert plain(tile) == {"size": 2.0, "ids": [3, 4], "name": ""}


@pytest.mark.parametrize("text, message", [
    ('{"size": 0, "ids": [1, 2]}', "f.json size: expected a number > 0.0"),
    ('{"size": 1e300, "ids": [1, 2]}', "f.json size: expected a finite number (at most 1e+12 in size)"),
    ('{"size": "big", "ids": [1, 2]}', "f.json size: expected a number, got a string"),
    ('{"size": 1, "ids": [1]}', "f.json ids: expected a list of length >= 2"),
    ('{"size": 1, "ids": [1, -2]}', "f.json ids[1]: expected a whole number >= 0"),
    ('{"ids": [1, 2]}', "f.json: lacks size"),
    ('{"size": 1, "ids": [1, 2], "nmae": "x"}', "f.json: has an unknown key nmae"),
    ('{"size": 1, "size": 2, "ids": [1, 2]}', "malformed JSON in f.json: the key 'size' appears twice"),
    ('{"size": NaN, "ids": [1, 2]}', "malformed JSON in f.json: NaN is not JSON"),
])
def test_a_bad_record_is_refused_naming_the_field(text, message):
    assert refusal(TILE, text) == message


def test_map_files_name_the_image_and_instance_of_a_bad_field():
    good = '{"obj_id": 1, "t": [0, 0, 1]}'
    assert refusal(SCENE, f'{{"0": [{good}], "3": [{good}, {{"obj_id": -1, "t": [0, 0, 1]}}]}}') == \
        "f.json image 3 gt 1 obj_id: expected a whole number >= 0"
    assert refusal(SCENE, '{"1": [{"obj_id": 1, "t": [0, 0, "a"]}]}') == \
        "f.json image 1 gt 0 t[2]: expected a number, got a string"
    assert refusal(SCENE, '{"x": []}') == "f.json: the key 'x' is not a valid image id"
    # An open record (BOP's) ignores keys it does not use.
    scene = SCENE.decode('{"5": [{"obj_id": 2, "t": [1, 2, 3], "cam_R_w2c": [1]}]}', "f.json")
    assert scene == {5: [Gt(obj_id=2, t=[1.0, 2.0, 3.0])]}


def test_write_checks_before_writing_and_read_gives_it_back(tmp_path):
    path = tmp_path / "tile.json"
    TILE.write(path, {"size": 1.5, "ids": [1, 2], "name": "a"})
    assert TILE.read(path) == Tile(1.5, [1, 2], "a")
    with pytest.raises(SogtError, match=r"^sogt would write a wrong tile file to .*tile.json ids: expected a list"):
        TILE.write(path, {"size": 1.5, "ids": [1]})
    assert TILE.read(path, plain=True) == {"size": 1.5, "ids": [1, 2], "name": "a"}  # left as it was
    with pytest.raises(SogtError, match=r"^missing tile file: "):
        TILE.read(tmp_path / "none.json")
    small = Schema("tile file", Tile, most_bytes=10)
    with pytest.raises(SogtError, match=r"more than a tile file may \(10\)"):
        small.read(path)


def test_convert_checks_python_objects_alike():
    assert TILE.convert({"size": 3, "ids": (5, 6)}, "recipe.toml") == Tile(3.0, [5, 6])
    with pytest.raises(SogtError, match=r"^recipe.toml: has an unknown key bad$"):
        TILE.convert({"size": 3, "ids": [5, 6], "bad": 1}, "recipe.toml")
    with pytest.raises(SogtError, match=r"^recipe.toml size: out of range$"):  # too big for a float
        TILE.convert({"size": 10**400, "ids": [5, 6]}, "recipe.toml")
    with pytest.raises(SogtError, match=r"^recipe.toml ids\[1\]: expected a whole number <= 4611686018427387904$"):
        TILE.convert({"size": 1, "ids": [5, 10**30]}, "recipe.toml")


def test_numbers_fixes_the_length_and_suggest_finds_near_names():
    three = msgspec.json.Decoder(numbers(3))
    assert three.decode(b"[1, 2, 3]") == [1.0, 2.0, 3.0]
    for wrong in (b"[1, 2]", b"[1, 2, 3, 4]"):
        with pytest.raises(msgspec.ValidationError):
            three.decode(wrong)
    assert suggest("obj_di", ["obj_id", "t"]) == "; did you mean obj_id?"
    assert suggest("zzz", ["obj_id"]) == ""
