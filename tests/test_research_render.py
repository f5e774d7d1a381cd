"""Research rendering: every parent -> child bone, overlay and grid layouts, labels, follow camera.
References: the joint positions themselves (pyramid apex/base), and pixel colours of rendered
frames (which side of the image a bone lands on follows from the geometry)."""
import numpy as np
import pytest

import skelanim
from conftest import gl_context
from skelanim import Asset, Clip, Pose, Skeleton, orient_bones, pose_to_world
from skelanim.runtime.orient import bone_pairs, branch_pairs, segment_bones

BG = np.array([0.13, 0.14, 0.17]) * 255


def _tee():
    """Root at the origin with three children: left (-1, 0, 0), right (+1, 0, 0) and up (0, 1, 0)."""
    sk, _ = Skeleton.build(["root", "left", "right", "up"], [-1, 0, 0, 0],
                           [[0, 0, 0], [-1, 0, 0], [1, 0, 0], [0, 1, 0]], np.tile([0, 0, 0, 1.0], (4, 1)))
    return sk


def test_segments_cover_every_parent_child_bone():
    sk = _tee()
    assert bone_pairs(sk).tolist() == [[0, 1], [0, 2], [0, 3]]
    assert branch_pairs(sk).tolist() == [[0, 2], [0, 3]]             # orient_bones only draws 0 -> 1
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(5, 4, 3)).astype(np.float32)
    m = segment_bones(pos, bone_pairs(sk))
    # base at the parent, apex (+Y of the unit pyramid) at the child, orthogonal axes of equal length
    np.testing.assert_allclose(m[..., :3, 3], pos[:, [0, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(m[..., :3, 3] + m[..., :3, 1], pos[:, [1, 2, 3]], atol=1e-5)
    a = m[..., :3, :3]
    g = np.einsum("...ji,...jk->...ik", a, a)
    L2 = np.sum((pos[:, [1, 2, 3]] - pos[:, [0, 0, 0]]) ** 2, -1)
    np.testing.assert_allclose(g, L2[..., None, None] * np.eye(3), atol=1e-4)


def _bone_pixels(img):
    return np.abs(img.astype(float) - BG).sum(-1) > 60


def test_renderer_draws_every_child_of_a_branching_joint():
    gl_context()
    from skelanim.render.renderer import Renderer, Camera
    sk = _tee()
    clip = Clip("still", 30, sk.rest_translations[None], sk.rest_rotations[None], np.ones((1, 4, 3)))
    asset = Asset(sk, [clip])
    w = pose_to_world(sk, Pose(clip.translations, clip.rotations, clip.scales))
    r = Renderer(asset, (200, 160))
    r.frame_bounds(w)
    r.grid_vao = None
    r.camera = Camera(np.array([-1.2, -0.2, -0.2]), np.array([1.2, 1.2, 0.2]), "Y", yaw=0.0, pitch=0.0)
    r.draw(np.eye(4, dtype=np.float32)[None].repeat(4, 0), orient_bones(sk, w)[0], show="bones")
    on = _bone_pixels(r.read())
    H, W = on.shape
    # camera looks down -Z from +Z: the 'left' child (-X) on the left, 'right' (+X) on the right
    assert on[:, : W // 2 - 10].sum() > 20, "the first child's bone is missing"
    assert on[:, W // 2 + 10:].sum() > 20, "the second child's bone is missing"
    assert on[: H // 3].sum() > 5, "the third child's bone is missing"


def _walker(F=12, dx=0.0, J=4):
    sk = _tee()
    base = np.array([[0, 1, 0], [-1, 1, 0], [1, 1, 0], [0, 2, 0]], np.float32)
    pos = np.stack([base + [dx * f, 0, 0] for f in range(F)])
    return sk, pos


def test_overlay_grid_labels_follow_and_files(tmp_path):
    gl_context()
    from skelanim.render.research import Sequence, render_sequences
    sk, pos = _walker(dx=0.5)
    red, green = (1.0, 0.1, 0.1), (0.1, 1.0, 0.1)
    gt = Sequence(pos, sk.parents, "ground truth", red)
    pr = Sequence(pos + [0, 0, 0.3], sk.parents, "prediction", green)
    ov = render_sequences([gt, pr], tmp_path / "o.mp4", size=(160, 120), labels=False)
    assert ov.shape == (12, 120, 160, 3)
    is_red = lambda im: (im[..., 0] > 150) & (im[..., 1] < 90)
    is_green = lambda im: (im[..., 1] > 150) & (im[..., 0] < 90)
    assert is_red(ov[5]).sum() > 10 and is_green(ov[5]).sum() > 10
    grid = render_sequences([gt, pr], tmp_path / "g.gif", layout="grid", size=(240, 120), labels=False)
    assert is_red(grid[3][:, :120]).sum() > 10 and is_red(grid[3][:, 120:]).sum() == 0
    assert is_green(grid[3][:, 120:]).sum() > 10 and is_green(grid[3][:, :120]).sum() == 0
    import imageio.v2 as imageio
    assert len(imageio.mimread(tmp_path / "g.gif")) == 12
    assert (tmp_path / "o.mp4").stat().st_size > 1000
    # follow camera: the body stays in the middle; a fixed camera sees it cross the view
    cx = lambda im: np.nonzero(is_red(im))[1].mean()
    fol = render_sequences([gt], size=(160, 120), labels=False)
    fix = render_sequences([gt], size=(160, 120), labels=False, follow=False)
    assert abs(cx(fol[0]) - cx(fol[-1])) < 4
    assert cx(fix[-1]) - cx(fix[0]) > 30
    # labels: text pixels in the top-left corner, legend swatch in the sequence's colour
    lab = render_sequences([gt, pr], size=(160, 120), follow=False)
    assert is_red(lab[0][6:20, 4:18]).sum() > 20 and is_green(lab[0][21:35, 4:18]).sum() > 20
    with pytest.raises(skelanim.SkelanimError, match="layout"):
        render_sequences([gt], layout="mosaic")


def test_sequence_from_a_branching_clip():
    gl_context()
    from skelanim.render.research import Sequence, render_sequences
    from conftest import asset
    a = skelanim.load(asset("bvh/cmu_12_01_walk.bvh"))
    s = Sequence.from_clip(a.skeleton, a.clip(), fps=10)
    assert s.num_frames == int(np.floor(a.clip().duration * 10 + 1e-6)) + 1 and len(s.pairs) == 30
    fr = render_sequences([s], size=(96, 96))
    assert fr.shape[0] == s.num_frames and _bone_pixels(fr[0]).sum() > 20


def test_readme_motion_research_example_runs(tmp_path, monkeypatch):
    """The README's 'For motion research' block as written: a loss that goes down and a video."""
    import re
    from pathlib import Path
    from conftest import ASSETS
    pytest.importorskip("torch", reason="PyTorch not installed (pip install torch==2.13.0)")
    gl_context()
    if not (ASSETS / "bvh" / "cmu_12_01_walk.bvh").exists():
        pytest.skip("../shared/assets not found")
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    sec = text.split("## For motion research", 1)[1].split("\n## ", 1)[0]
    code = re.findall(r"```python\n(.*?)```", sec, re.S)[0]
    repo = tmp_path / "repo"
    repo.mkdir()
    (tmp_path / "shared").symlink_to(ASSETS.parent)             # ../shared/assets from the repo root
    monkeypatch.chdir(repo)
    import torch
    threads = torch.get_num_threads()
    torch.set_num_threads(1)             # the 2-core test machine is shared: no thread oversubscription
    try:
        torch.manual_seed(0)
        ns = {}
        exec(compile(code, "README.md", "exec"), ns)
        fk, a, gt, mask = ns["fk"], ns["a"], ns["gt"], ns["mask"]
        rot = torch.tensor(a["rotations"])
        with torch.no_grad():
            exact = ((fk(rot) - gt)[mask] ** 2).mean()                   # FK of the true rotations
            start = ((fk(rot + 0.3 * torch.randn(rot.shape)) - gt)[mask] ** 2).mean()
        assert float(exact) < 1e-10
        assert ns["loss"].item() < 0.5 * float(start)                    # the gradient steps fit the motion
    finally:
        torch.set_num_threads(threads)
    assert (repo / "compare.mp4").stat().st_size > 10000
