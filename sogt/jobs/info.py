"""`sogt info`: the Mitsuba variant, versions and the object sets this machine can see."""

from __future__ import annotations

from pathlib import Path

from ..bop import paths


def _torch_line() -> str:
    import importlib.util

    if importlib.util.find_spec("torch") is None:
        return "not installed (pip install 'sogt[train]')"
    import torch
    import torchvision

    device = f"cuda ({torch.cuda.get_device_name()})" if torch.cuda.is_available() else "cpu"
    return f"torch {torch.__version__}, torchvision {torchvision.__version__}, device {device}"


def info_lines(bop_root: str | None = None) -> list[str]:
    import drjit
    import mitsuba
    import numpy
    import trimesh

    from .. import __version__
    from ..catalog.demo import DEMO_OBJECTS
    from ..catalog.lookup import bop_root_from
    from ..catalog.presets import PRESETS
    from ..render.variant import find_libllvm, gpu_present, set_variant

    variant = set_variant()
    root = bop_root_from(bop_root)
    lines = [
        f"sogt {__version__}",
        f"mitsuba {mitsuba.__version__}, drjit {drjit.__version__}, numpy {numpy.__version__}, trimesh {trimesh.__version__}",
        f"variant: {variant}" + (" (sogt render needs llvm or cuda)"
                                 if variant.startswith("scalar") else ""),
        f"libLLVM: {find_libllvm() or 'not found (apt-get install libllvm19)'}",
        f"GPU: {'yes' if gpu_present() else 'no'}",
        f"trainer: {_torch_line()}",
        "object sets:",
        f"  demo: {len(DEMO_OBJECTS)} objects (embedded, from pybullet_data)",
    ]
    for name, preset in PRESETS.items():
        models = Path(root, preset.dataset, paths.MODELS) if root else None
        where = f"found at {models}" if models and models.is_dir() else "models not found (--bop-root or SOGT_BOP_ROOT)"
        lines.append(f"  {name}: {len(preset.obj_ids)} objects, {where}")
    return lines
