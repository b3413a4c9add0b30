"""Object sets: meshes in millimetres, models_info, presets and the embedded demo set."""

from .mesh import ObjectModel, load_mesh, object_from_mesh
from .models_info import compute_models_info, exact_diameter
from .lookup import load_object_set
from .objectset import ObjectSet, load_models_dir
from .presets import PRESETS, Preset

__all__ = [
    "ObjectModel", "ObjectSet", "PRESETS", "Preset", "compute_models_info", "exact_diameter",
    "load_mesh", "load_models_dir", "load_object_set", "object_from_mesh",
]
