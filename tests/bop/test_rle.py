"""sogt.bop.rle: COCO's uncompressed RLE against a slow pixel-by-pixel reference, hand cases
and round trips."""

import numpy as np
import pytest

from sogt.bop import records
from sogt.bop.rle import binary_mask_to_rle, rle_to_binary_mask


def _rle_by_loop(mask) -> list[int]:
    """COCO's counts walked pixel by pixel: down each column, columns left to right, runs
    alternating from a run of zeros."""
    h, w = mask.shape
    counts, current, run = [], False, 0
    for x in range(w):
        for y in range(h):
            if bool(mask[y, x]) != current:
                counts.append(run)
                current, run = not current, 0
            run += 1
    counts.append(run)
    return counts


def test_a_column_is_one_run_in_column_major_order():
    # The left column set: one run of 2 after an empty run of zeros (row-major would give 5 runs).
    mask = np.array([[1, 0], [1, 0]], bool)
    assert binary_mask_to_rle(mask) == {"counts": [0, 2, 2], "size": [2, 2]}
    mask = np.array([[0, 1, 1]], bool)
    assert binary_mask_to_rle(mask) == {"counts": [1, 2], "size": [1, 3]}


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (5, 1), (6, 9), (13, 4)])
def test_random_masks_match_the_loop_and_round_trip(shape):
    rng = np.random.default_rng(sum(shape))
    for density in (0.0, 0.1, 0.5, 0.9, 1.0):
        mask = rng.random(shape) < density
        rle = binary_mask_to_rle(mask)
        assert rle["counts"] == _rle_by_loop(mask)
        assert rle["size"] == list(shape)
        assert sum(rle["counts"]) == mask.size
        np.testing.assert_array_equal(rle_to_binary_mask(rle), mask)


def test_uniform_masks_and_non_bool_input():
    assert binary_mask_to_rle(np.zeros((3, 4), bool))["counts"] == [12]
    assert binary_mask_to_rle(np.ones((3, 4), bool))["counts"] == [0, 12]
    # A 0/255 uint8 PNG mask encodes as its bool mask does.
    mask = np.array([[0, 255], [255, 0]], np.uint8)
    assert binary_mask_to_rle(mask) == binary_mask_to_rle(mask > 0)


def test_the_encoding_is_a_valid_rle_record_and_survives_json():
    import json

    mask = np.random.default_rng(4).random((7, 5)) < 0.4
    rle = json.loads(json.dumps(binary_mask_to_rle(mask)))
    # The declared record a shard's mask members are read with accepts it as written.
    decoded = records.IMAGE_MASKS.decode(json.dumps({"0": rle}), "masks")[0]
    np.testing.assert_array_equal(rle_to_binary_mask({"counts": decoded.counts, "size": decoded.size}), mask)
