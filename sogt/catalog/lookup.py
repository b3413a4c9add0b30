"""Finding an object set by name: the embedded demo set, a BOP preset (lm, lmo, ycbv) under
the BOP root, or a models folder."""

from __future__ import annotations

import os
from pathlib import Path

from ..bop import paths
from ..errors import SogtError
from .demo import demo_object_set
from .objectset import ObjectSet, check_scale, id_list, available_obj_ids, load_models_dir
from .presets import PRESETS


def bop_root_from(bop_root: str | os.PathLike | None) -> str | None:
    return str(bop_root) if bop_root else os.environ.get("SOGT_BOP_ROOT") or None


def load_object_set(
    spec: str,
    bop_root: str | os.PathLike | None = None,
    obj_ids: list[int] | None = None,
    scale: float = 1.0,
) -> ObjectSet:
    """Resolve `spec`: 'demo', a preset name (lm, lmo, ycbv) or a path to a models folder.

    Presets look for BOP_ROOT/<dataset>/models, with BOP_ROOT from `bop_root` or the
    SOGT_BOP_ROOT environment variable; when absent the error says what to download.
    """
    check_scale(scale)
    if spec == "demo":
        objset = demo_object_set()
        if obj_ids is not None:
            objset.objects = {i: objset[i] for i in obj_ids}
        return objset
    preset = PRESETS.get(spec)
    if preset is None:
        if Path(spec).is_dir():
            return load_models_dir(spec, obj_ids, scale)
        raise SogtError(
            f"unknown object set '{spec}': use demo, {', '.join(PRESETS)} or a models folder"
        )
    root = bop_root_from(bop_root)
    models_dir = Path(root, preset.dataset, paths.MODELS) if root else None
    if models_dir is None or not models_dir.is_dir():
        found = f"no {models_dir}" if models_dir else "no BOP root given"
        raise SogtError(f"{preset.name} models not found ({found}): {preset.download_hint(root)}")
    if obj_ids is None:
        # A folder may hold more (lmo_models.zip ships all 15 LM objects) or fewer models.
        present = set(available_obj_ids(models_dir))
        ids = [i for i in preset.obj_ids if i in present]
        if not ids:
            raise SogtError(f"{models_dir} holds none of {preset.name}'s objects: {preset.download_hint(root)}")
    else:
        ids = list(obj_ids)
    outside = [i for i in ids if i not in preset.names]
    if outside:
        raise SogtError(f"unknown obj_id {id_list(outside)} for preset {preset.name} (known: {id_list(preset.obj_ids)})")
    objset = load_models_dir(models_dir, ids, scale, name=preset.name)
    for obj_id, obj in objset.objects.items():
        obj.name = preset.names[obj_id]
    objset.K = preset.K_array
    objset.width, objset.height = preset.width, preset.height
    objset.symmetric_ids = preset.symmetric_ids
    return objset
