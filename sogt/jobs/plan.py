"""Where a render's images go: drops of a recipe's views, scene folders of drops, and the
shards that split the folders between machines (sogt render's plan, shared by the job and
its drop workers)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..bop import paths
from ..bop.writer import IMAGES_PER_SCENE
from ..errors import SogtError

# BOP names scene folders and images with six digits.
MAX_SCENES = 1_000_000
MAX_IMAGES_PER_SCENE = 1_000_000


@dataclass(frozen=True)
class RenderPlan:
    """Where each of n images goes: drops of `per_drop` views, `drops_per_scene` per folder."""

    n: int
    per_drop: int
    images_per_scene: int = IMAGES_PER_SCENE

    @property
    def drops_per_scene(self) -> int:
        return max(1, self.images_per_scene // self.per_drop)

    @property
    def n_drops(self) -> int:
        return math.ceil(self.n / self.per_drop)

    @property
    def n_scenes(self) -> int:
        return math.ceil(self.n_drops / self.drops_per_scene)

    def views(self, g: int) -> int:
        return min(self.per_drop, self.n - g * self.per_drop)

    def scene_of(self, g: int) -> tuple[int, int]:
        """(scene folder, drop index inside it) of drop g."""
        return g // self.drops_per_scene, g % self.drops_per_scene

    def drops(self, scene: int) -> list[int]:
        first = scene * self.drops_per_scene
        return list(range(first, min(first + self.drops_per_scene, self.n_drops)))

    def im_id(self, g: int, view: int) -> int:
        return self.scene_of(g)[1] * self.per_drop + view

    def keys(self, scene: int) -> list[str]:
        return [paths.image_key(scene, self.im_id(g, c)) for g in self.drops(scene) for c in range(self.views(g))]

    def check(self) -> None:
        """Refuse plans whose scene or image ids do not fit BOP's six digits."""
        if self.images_per_scene > MAX_IMAGES_PER_SCENE:
            raise SogtError(f"--images-per-scene {self.images_per_scene}: at most {MAX_IMAGES_PER_SCENE:,} "
                            f"(BOP's six-digit image ids)")
        if self.n_scenes > MAX_SCENES:
            raise SogtError(f"--n {self.n:,} needs {self.n_scenes:,} scene folders of {self.images_per_scene} images; "
                            f"BOP's six-digit names allow {MAX_SCENES:,} (raise --images-per-scene or lower --n)")


def parse_shard(text: str | None) -> tuple[int, int]:
    if not text:
        return 0, 1
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise SogtError(f"--shard takes k/N (for example 0/4), got '{text}'") from None
    if not (n >= 1 and 0 <= k < n):
        raise SogtError(f"--shard {text}: need 0 <= k < N")
    return k, n
