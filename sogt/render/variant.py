"""Choosing the Mitsuba variant: cuda on a GPU, llvm with libLLVM >= 16, scalar otherwise.

drjit reads DRJIT_LIBLLVM_PATH when its LLVM backend starts, so this module finds a usable
libLLVM before mitsuba is first imported.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import subprocess
import warnings
from pathlib import Path

import numpy as np

from ..errors import SogtError, SogtWarning
from ..interrupts import held_back

MIN_LLVM = 16
VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
_LLVM_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
)


def _llvm_major(path: str) -> int:
    found = re.findall(r"LLVM[-.]?(\d+)", Path(path).name) or re.findall(r"llvm-(\d+)", path)
    return int(found[0]) if found else 0


def find_libllvm() -> str | None:
    """Path of the newest libLLVM >= 16 (DRJIT_LIBLLVM_PATH first), or None."""
    given = os.environ.get("DRJIT_LIBLLVM_PATH")
    if given and Path(given).is_file():
        return given
    candidates = [p for pattern in _LLVM_GLOBS for p in glob.glob(pattern)]
    usable = sorted((p for p in candidates if _llvm_major(p) >= MIN_LLVM), key=_llvm_major)
    return usable[-1] if usable else None


def gpu_present() -> bool:
    """Whether an NVIDIA GPU is visible (device nodes or nvidia-smi)."""
    if os.environ.get("CUDA_VISIBLE_DEVICES", None) in ("", "-1"):
        return False
    if glob.glob("/dev/nvidia[0-9]*"):
        return True
    smi = shutil.which("nvidia-smi")
    if smi is None:
        return False
    try:
        return subprocess.run([smi, "-L"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def _asked(prefer: str | None) -> str | None:
    """The variant the user asked for: `prefer`, else $SOGT_VARIANT, else None."""
    return prefer or os.environ.get("SOGT_VARIANT") or None


def choose_variant(prefer: str | None = None) -> str:
    """The variant to use: `prefer` if given, else $SOGT_VARIANT if set, else cuda, llvm,
    scalar in that order."""
    prefer = _asked(prefer)
    if prefer:
        if prefer not in VARIANTS:
            raise SogtError(f"unknown variant '{prefer}' (choose from {', '.join(VARIANTS)})")
        return prefer
    if gpu_present():
        return "cuda_ad_rgb"
    if find_libllvm():
        return "llvm_ad_rgb"
    return "scalar_rgb"


def require_path_tracer(variant: str) -> None:
    """Raise SogtError unless `variant` can run the RGB pass: it path traces a whole view as
    one wave of lanes (render/sampling.py), which the scalar variant, one ray per call, cannot."""
    if variant.startswith("scalar"):
        fix = ("choose --variant llvm_ad_rgb (or leave --variant and SOGT_VARIANT unset)" if find_libllvm() else
               f"install libLLVM >= {MIN_LLVM} (apt-get install libllvm19) or run where a GPU is")
        raise SogtError(f"the RGB pass path traces with the llvm or cuda variant, not '{variant}': {fix}")


_active: str | None = None


def set_variant(prefer: str | None = None) -> str:
    """Select and activate a Mitsuba variant once per process; returns its name."""
    explicit = _asked(prefer)
    wanted = choose_variant(explicit)
    if _active == wanted:
        return _active
    libllvm = find_libllvm()
    if libllvm:
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", libllvm)
    with held_back():  # a Ctrl-C in the middle leaves drjit's native modules half made
        return _start_variant(wanted, explicit, libllvm)


def _start_variant(wanted: str, explicit: str | None, libllvm: str | None) -> str:
    global _active
    import mitsuba as mi

    tried = [wanted] + [v for v in VARIANTS[VARIANTS.index(wanted) + 1:]]
    for variant in tried:
        if variant == "llvm_ad_rgb" and not libllvm:
            continue
        try:
            mi.set_variant(variant)
            if variant != "scalar_rgb":
                import drjit as dr

                dr.eval(mi.Float(1.0) + 1.0)  # fails here if the backend cannot start
        except Exception:
            continue
        if variant != wanted or (variant == "scalar_rgb" and not explicit):
            warnings.warn(
                f"Mitsuba runs the slow '{variant}' variant; install libLLVM >= {MIN_LLVM} "
                "(apt-get install libllvm19) for the fast CPU backend", SogtWarning, stacklevel=3,
            )
        _active = variant
        return variant
    raise SogtError("no Mitsuba variant could be started")


def start_device(prefer: str | None = None, threads: int | None = None) -> str:
    """`set_variant`, then drjit's thread count (None: one per core); returns the variant."""
    name = set_variant(prefer)
    if threads is not None and not name.startswith("scalar"):
        import drjit as dr

        dr.set_thread_count(threads)
    return name


def active_variant() -> str | None:
    return _active


# drjit maps a contiguous numpy buffer instead of copying it, and its LLVM kernels load whole
# packets of lanes (16 with AVX-512): a mapped array that ends inside a packet is read past its
# end, a segfault where that is the end of a page. 64 elements bound every packet width.
_PACKET = 64


def device_array(kind, values):
    """A drjit array of type `kind` holding numpy `values` (flattened, cast to kind's element
    type), in a buffer padded to whole LLVM packets so that no kernel reads past its end."""
    import drjit as dr

    dtype = {dr.VarType.Float32: np.float32, dr.VarType.Float64: np.float64, dr.VarType.UInt32: np.uint32,
             dr.VarType.Int32: np.int32, dr.VarType.Bool: np.bool_}[dr.type_v(kind)]
    values = np.asarray(values).ravel()
    padded = np.zeros(-(-max(len(values), 1) // _PACKET) * _PACKET, dtype)
    padded[:len(values)] = values
    return kind(padded[:len(values)])


def mesh_buffer(params, key: str, values):
    """A flat array for a mesh parameter, in the parameter's own type (the array types differ
    between the scalar and the JIT variants)."""
    return device_array(type(params[key]), values)
