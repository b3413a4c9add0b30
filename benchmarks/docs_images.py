"""Make the pictures in docs/images (see docs/images/README.md).

Run: python3 benchmarks/docs_images.py [--before-tree DIR] [--only materials]
(--before-tree: a checkout of sogt before issue 15, for the "before" panel of materials.png).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sogt.bop.writer import write_models  # noqa: E402
from sogt.catalog.demo import pybullet_data_path  # noqa: E402
from sogt.catalog.mesh import load_mesh, object_from_mesh  # noqa: E402
from sogt.scene.material import normal_map  # noqa: E402

IMAGES = ROOT / "docs" / "images"
MATERIALS_VIEW = ["--objects", "demo", "--n", "1", "--spp", "64", "--seed", "5"]


def far_recipe(tree: Path, out: Path) -> Path:
    """The tree's BOP recipe with cameras 1.2-1.5 m away and 10-35 deg up, so that the picture
    shows the floor and the walls (the BOP shell's low elevations)."""
    text = (tree / "scenes" / "bop.toml").read_text()
    lines = [("radius = [1200.0, 1500.0]" if line.startswith("radius =") else
              "elevation = [10.0, 35.0]" if line.startswith("elevation =") else line) for line in text.splitlines()]
    out.write_text("\n".join(lines) + "\n")
    return out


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
        image.save(IMAGES / f"{name}_{path.name}", optimize=True)


def cc_style_folder(root: Path) -> Path:
    """A small cc_textures-style folder from two photo textures that pybullet_data ships (a
    wood table top, stadium grass): NAME/NAME_1K-PNG_{Color,Roughness,NormalGL}.png, the
    roughness and the height of the normal map taken from the photo's luminance."""
    photos = {"Table01": "table/table.png", "Grass02": "roboschool/models_outdoor/stadium/stadium_grass.jpg"}
    for name, rel in photos.items():
        colour = np.asarray(Image.open(pybullet_data_path() / rel).convert("RGB").resize((512, 512), Image.BOX))
        luma = colour.astype(float).mean(axis=2) / 255.0
        folder = root / name
        folder.mkdir(parents=True)
        Image.fromarray(colour).save(folder / f"{name}_1K-PNG_Color.png")
        Image.fromarray((np.clip(0.55 + 0.4 * (luma.mean() - luma), 0, 1) * 255).astype(np.uint8)).save(
            folder / f"{name}_1K-PNG_Roughness.png")
        Image.fromarray((normal_map(luma, 6.0) * 255 + 0.5).astype(np.uint8)).save(folder / f"{name}_1K-PNG_NormalGL.png")
    return root


def first_rgb(cli: list[str], args: list[str], out: Path) -> Image.Image:
    subprocess.run(cli + ["render", "--out", str(out)] + args, check=True)
    return Image.open(sorted((out / "train_pbr" / "000000" / "rgb").glob("*"))[0]).convert("RGB")


def labelled_row(panels: dict[str, Image.Image], scale: float = 0.5) -> Image.Image:
    from PIL import ImageDraw

    small = [im.resize((int(im.width * scale), int(im.height * scale)), Image.LANCZOS) for im in panels.values()]
    row = Image.new("RGB", (sum(im.width for im in small), small[0].height))
    x = 0
    for label, im in zip(panels, small):
        row.paste(im, (x, 0))
        draw = ImageDraw.Draw(row)
        draw.rectangle([x, 0, x + 7 * len(label) + 8, 14], fill=(0, 0, 0))
        draw.text((x + 4, 2), label, fill=(255, 255, 255))
        x += im.width
    return row


def materials(tmp: Path, before_tree: Path | None) -> None:
    """materials.png: the same command before issue 15, now, and with a cc_textures-style
    folder; materials_before.png keeps the first panel for runs without --before-tree."""
    cli = [sys.executable, str(ROOT / "cli.py")]
    before_path = IMAGES / "materials_before.png"
    if before_tree is not None:
        recipe = ["--recipe", str(far_recipe(before_tree, tmp / "before.toml"))]
        first_rgb([sys.executable, str(before_tree / "cli.py")], MATERIALS_VIEW + recipe, tmp / "before").save(before_path)
    folder = cc_style_folder(tmp / "cc")
    view = MATERIALS_VIEW + ["--recipe", str(far_recipe(ROOT, tmp / "now.toml"))]
    panels = {
        "before (two-colour patterns)": Image.open(before_path),
        "now: procedural PBR (default)": first_rgb(cli, view, tmp / "after"),
        "now: --textures cc_textures-style folder": first_rgb(cli, view + ["--textures", str(folder)], tmp / "cc_out"),
    }
    labelled_row(panels).save(IMAGES / "materials.png", optimize=True)
    swatches().save(IMAGES / "materials_families.png", optimize=True)


def swatches(per_family: int = 4, res: int = 160) -> Image.Image:
    """Each procedural family, `per_family` draws, path traced on a 1.2 m plane seen at 40 deg
    under a point light and a dim sky (one row per family)."""
    import mitsuba as mi
    from scipy.spatial.transform import Rotation

    from sogt.render.rgb import plane_bsdf
    from sogt.render.variant import set_variant
    from sogt.scene.procedural import FAMILIES, procedural_material
    from sogt.camera import Camera
    from sogt.testing import render_shapes

    set_variant(None)
    K = np.array([[res * 1.2, 0, (res - 1) / 2], [0, res * 1.2, (res - 1) / 2], [0, 0, 1]])
    R_w2c = Rotation.from_euler("x", 180 + 40, degrees=True).as_matrix().T  # looks at the origin, 40 deg off vertical
    centre = np.array([0.0, -np.sin(np.radians(40)), np.cos(np.radians(40))]) * 800.0
    lights = {"light": {"type": "point", "position": [0.4, 0.6, 0.9], "intensity": {"type": "rgb", "value": 1.2}},
              "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.25}}}
    rows = []
    for family in FAMILIES:
        row = []
        for k in range(per_family):
            material = procedural_material(np.random.default_rng([k, FAMILIES.index(family)]), family=family)
            plane = {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([0.6, 0.6, 1.0]),
                     "bsdf": plane_bsdf(material, (1200.0 / material.tile_mm,) * 2)}
            linear = render_shapes({"plane": plane}, lights, (R_w2c, -R_w2c @ centre), Camera(K, res, res), seed=k)
            srgb = mi.Bitmap(linear.astype(np.float32)).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, True)
            row.append(np.array(srgb))
        rows.append(np.concatenate(row, axis=1))
    return Image.fromarray(np.concatenate(rows, axis=0))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--before-tree", type=Path, help="a checkout of sogt before issue 15 (materials.png)")
    ap.add_argument("--only", choices=("sheets", "materials"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.only in (None, "materials"):
            materials(tmp, args.before_tree)
        if args.only in (None, "sheets"):
            sheets("demo", ["--objects", "demo"], tmp)
            lmo_models(tmp / "bop")
            sheets("lmo", ["--objects", "lmo", "--bop-root", str(tmp / "bop")], tmp)


if __name__ == "__main__":
    main()
