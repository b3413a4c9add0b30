"""Presets of the BOP datasets sogt knows: object ids, names, camera, symmetric objects."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BOP_DOWNLOAD_URL = "https://bop.felk.cvut.cz/datasets/"

_LM_NAMES = {
    1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup", 8: "driller",
    9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone",
}
_LM_K = ((572.4114, 0.0, 325.2611), (0.0, 573.57043, 242.04899), (0.0, 0.0, 1.0))
_YCBV_NAMES = {
    1: "002_master_chef_can", 2: "003_cracker_box", 3: "004_sugar_box", 4: "005_tomato_soup_can",
    5: "006_mustard_bottle", 6: "007_tuna_fish_can", 7: "008_pudding_box", 8: "009_gelatin_box",
    9: "010_potted_meat_can", 10: "011_banana", 11: "019_pitcher_base", 12: "021_bleach_cleanser",
    13: "024_bowl", 14: "025_mug", 15: "035_power_drill", 16: "036_wood_block", 17: "037_scissors",
    18: "040_large_marker", 19: "051_large_clamp", 20: "052_extra_large_clamp", 21: "061_foam_brick",
}
_YCBV_K = ((1066.778, 0.0, 312.9869), (0.0, 1067.487, 241.3109), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class Preset:
    """A BOP dataset's object set and camera.

    K is the dataset's 3x3 intrinsic matrix (pixels), with pixel centres at integer
    coordinates; width/height in pixels; camera_radius_mm is the BOP recipe's shell.
    """

    name: str
    dataset: str
    names: dict
    K: tuple
    width: int
    height: int
    symmetric_ids: tuple
    camera_radius_mm: tuple

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.names)

    @property
    def K_array(self) -> np.ndarray:
        return np.array(self.K, dtype=np.float64)

    def download_hint(self, bop_root: str | None) -> str:
        where = bop_root or "$SOGT_BOP_ROOT"
        return (
            f"download {self.dataset}_models.zip from {BOP_DOWNLOAD_URL} and unzip it in {where} so that "
            f"{where}/{self.dataset}/models/models_info.json exists; then pass --bop-root DIR "
            f"or set SOGT_BOP_ROOT"
        )


PRESETS = {
    # Symmetric ids are those scored with ADD-S in the literature (PoseCNN, GDR-Net, SO-Pose);
    # the BOP metrics take their symmetries from models_info instead.
    "lm": Preset("lm", "lm", _LM_NAMES, _LM_K, 640, 480, (3, 7, 10, 11), (350.0, 1500.0)),
    "lmo": Preset(
        "lmo", "lmo", {i: _LM_NAMES[i] for i in (1, 5, 6, 8, 9, 10, 11, 12)},
        _LM_K, 640, 480, (10, 11), (350.0, 1500.0),
    ),
    "ycbv": Preset(
        "ycbv", "ycbv", _YCBV_NAMES, _YCBV_K, 640, 480, (13, 16, 19, 20, 21), (610.0, 1240.0),
    ),
}
