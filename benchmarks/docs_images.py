"""Make the contact sheets in docs/images (see docs/images/README.md)."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sogt.bop.writer import write_models  # noqa: E402
from sogt.catalog.mesh import load_mesh, object_from_mesh  # noqa: E402


def lmo_models(bop_root: Path) -> None:
    shared = ROOT.parent / "shared" / "meshes"
    ape = load_mesh(shared / "linemod_ape" / "ape.ply")
    v = np.asarray(ape.vertices)
    ape.vertices = v - (v.min(0) + v.max(0)) / 2
    objects = {1: object_from_mesh(ape, 1, name="ape")}
    for obj_id, rel in ((5, "obj_000001.ply"), (6, "obj_000002.ply")):
        objects[obj_id] = object_from_mesh(load_mesh(shared / "ycbv_bop" / rel), obj_id)
    write_models(bop_root / "lmo" / "models", objects)


def sheets(name: str, render_args: list[str], tmp: Path, n: int = 2) -> None:
    out = tmp / name
    cli = [sys.executable, str(ROOT / "cli.py")]
    subprocess.run(cli + ["render", "--n", str(n), "--spp", "64", "--layout", "both", "--out", str(out)] + render_args,
                   check=True)
    subprocess.run(cli + ["show", str(out), "--n", str(n), "--out", str(out / "sheets")], check=True)
    for path in sorted((out / "sheets").glob("*.png")):
        image = Image.open(path)
        image = image.resize((image.width // 2, image.height // 2), Image.LANCZOS)
        image.save(ROOT / "docs" / "images" / f"{name}_{path.name}", optimize=True)


def main():
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        sheets("demo", ["--objects", "demo"], tmp)
        lmo_models(tmp / "bop")
        sheets("lmo", ["--objects", "lmo", "--bop-root", str(tmp / "bop")], tmp)


if __name__ == "__main__":
    main()
