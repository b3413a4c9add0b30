"""sogt.jobs.show: contact sheets whose panels are the image's data, placed where they belong."""

import imageio.v3 as iio
import numpy as np

from sogt.bop import paths
from sogt.bop.scenewise import SceneReader, read_rgb, rgb_file
from sogt.jobs.show import depth_colors, run_show

TITLE_ROWS = 17  # each panel's title bar covers its top rows


def test_sheets_hold_the_rgb_and_the_targets_where_the_objects_are_visible(rendered, tmp_path):
    written = run_show(rendered, "train_pbr", n=3, out=tmp_path / "sheets")
    scene = SceneReader(paths.scene_dir(rendered / "train_pbr", 0))
    second = SceneReader(paths.scene_dir(rendered / "train_pbr", 1))
    keys = [paths.image_key(0, i) for i in scene.im_ids] + [paths.image_key(1, i) for i in second.im_ids]
    assert [p.name for p in written] == [f"{k}.png" for k in keys[:3]]  # the split's first images, in order
    path = written[0]
    im_id = scene.im_ids[0]
    sheet = iio.imread(path)
    rgb = read_rgb(rgb_file(scene.path, im_id))
    H, W = rgb.shape[:2]
    assert sheet.shape == (2 * H, 3 * W, 3)
    panel = lambda k: sheet[(k // 3) * H:(k // 3 + 1) * H, (k % 3) * W:(k % 3 + 1) * W]  # noqa: E731
    assert np.array_equal(panel(0)[TITLE_ROWS:], rgb[TITLE_ROWS:])
    visible = np.zeros((H, W), bool)
    for ins in scene.frame(im_id).instances:
        visible |= scene.mask(im_id, ins.gt_id, paths.MASK_VISIB, (W, H))
    p0 = panel(3)[TITLE_ROWS:].any(axis=2)
    want = visible[TITLE_ROWS:]
    assert not (p0 & ~want).any()  # P0 only on visible pixels
    assert p0.sum() >= 0.95 * want.sum() > 0  # and on (almost) all of them: black only at Ω's corner
    depth = scene.depth(im_id, size=(W, H))
    assert np.array_equal(panel(2)[TITLE_ROWS:], depth_colors(depth)[TITLE_ROWS:])


def test_depth_colours_are_bright_near_dark_far_and_black_without_depth():
    depth = np.array([[0.0, 500.0, 1000.0, 1500.0]])
    c = depth_colors(depth).astype(int)
    assert (c[0, 0] == 0).all()
    assert c[0, 1].sum() > c[0, 2].sum() > c[0, 3].sum()


def test_panels_without_their_data_say_so(rendered, tmp_path):
    """Without targets/ and depth/ those panels are black below their title, and the title
    goes on past its usual end to say what is missing."""
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(rendered, root)
    for scene in (root / "train_pbr").iterdir():
        for sub in ("targets", paths.DEPTH_DIR):
            shutil.rmtree(scene / sub, ignore_errors=True)
    sheet = iio.imread(run_show(root, "train_pbr", n=1, out=tmp_path / "sheets")[0])
    H, W = sheet.shape[0] // 2, sheet.shape[1] // 3
    for k, title in ((2, "depth"), (3, "P0 (xyz in the cuboid)"), (4, "Q0 plane x (y, z)")):
        tile = sheet[(k // 3) * H:(k // 3 + 1) * H, (k % 3) * W:(k % 3 + 1) * W]
        assert not tile[TITLE_ROWS:].any()
        assert tile[:TITLE_ROWS, 8 * len(title) + 12:].max() > 128, title  # the note's text
