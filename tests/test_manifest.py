"""sogt.manifest: recorded settings compared with a new run's, in one readable line."""

import pytest

from sogt.manifest import differences, normalised, summary


def test_normalised_is_what_json_reads_back():
    assert normalised({"a": (1, 2), "b": {"c": (3.5,)}, 4: None}) == {"a": [1, 2], "b": {"c": [3.5]}, "4": None}
    with pytest.raises(ValueError):
        normalised({"x": float("nan")})  # a manifest never holds a NaN


def test_differences_name_each_dotted_key_once():
    recorded = {"n": 10, "recipe": {"render": {"spp": 64, "denoise": True}}, "objects": {"digest": "a" * 64}}
    wanted = {"n": 10, "recipe": {"render": {"spp": 16, "denoise": True}}, "objects": {"digest": "b" * 64},
              "split": "train_pbr"}
    assert differences(recorded, wanted) == [
        "recipe.render.spp: 64 there, 16 now",
        "split: None there, 'train_pbr' now",
        "objects.digest: changed",  # two content digests: not printed in full, and last
    ]
    # The option a user changed comes before the digests that changed with it.
    fewer = differences({"objects": {"obj_ids": [1, 2, 3], "digest": {str(i): "c" * 64 for i in (1, 2, 3)}}},
                        {"objects": {"obj_ids": [1, 2], "digest": {str(i): "c" * 64 for i in (1, 2)}}})
    assert fewer[0] == "objects.obj_ids: [1, 2, 3] there, [1, 2] now" and fewer[1].startswith("objects.digest.3: ")
    assert differences(wanted, wanted) == []
    assert differences("not a dict", {"n": 1}) == ["n: None there, 1 now"]


def test_long_values_are_cut_and_the_summary_counts_the_rest():
    found = differences({"k": "x" * 100}, {"k": "y"})
    assert found == ["k: '" + "x" * 38 + "… there, 'y' now"]
    assert summary(["a", "b", "c", "d", "e"]) == "a; b; c (and 2 more)"
    assert summary(["a"]) == "a"
