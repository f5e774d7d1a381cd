"""The README's compression claims, read from the README's own text (whoever changes the codec or
its error metric updates the README, and this test follows), and byte counts checked against the
package file's table of contents (not against the code that computes the report)."""
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from conftest import ASSETS, asset, toc_entries
from skelanim.cli import main
from skelanim.io import load
from skelanim.package.assets import load_package
from skelanim.math import trs_to_mat

README = Path(__file__).resolve().parents[1] / "README.md"
RAW_BYTES_PER_JOINT_FRAME = 40     # dense float32 T (3) + R (4) + S (3): the ratio's denominator (README)


def _readme_headline():
    text = README.read_text()
    sec = text[text.index("## Compression"):]
    block = re.search(r"```\n\$ (skelanim compress [^\n]*)\n(.*?)```", sec, re.S)
    cmd, out = block.group(1), block.group(2)
    # the table row as `skelanim compress` prints it: clip, keys/frames, bytes, ratio, max, mean, p99, ACL
    clip = re.search(r"^(\S+)\s+(\d+)/(\d+)\s+(\d+)\s+(\d+\.\d+)\s+(\d+\.\d+)\s+(\d+\.\d+)"
                     r"\s+(\d+\.\d+)(?:\s+(\d+\.\d+))?", out, re.M)
    pkg = re.search(r"^package (\S+): (\d+) bytes .*clip ratio over the whole file (\d+\.\d+):1", out, re.M)
    bold = re.search(r"\*\*(\d+\.\d+):1 over the whole package[^*]*?(\d+\.\d+) cm\*\*", sec, re.S)
    assert clip and pkg and bold, "README's compression section no longer has the headline this test reads"
    return shlex.split(cmd), clip.groups(), pkg.groups(), bold.groups()


def test_readme_compression_headline(tmp_path, capsys):
    argv, (name, kept, frames, nbytes, ratio, mx, mean, p99, acl), (_, pkg_bytes, pkg_ratio), (b_ratio, b_max) = \
        _readme_headline()
    assert (b_ratio, b_max) == (pkg_ratio, mx)          # the bold headline is the printed run
    assert argv[:2] == ["skelanim", "compress"]
    args = argv[2:]
    src = args[0]
    assert src.startswith("../shared/assets/")
    src_path = asset(src[len("../shared/assets/"):])
    out = tmp_path / "jumps.spu"
    args = [str(src_path)] + args[1:]
    args[args.index("-o") + 1] = str(out)
    capsys.readouterr()
    assert main(["compress", *args, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    r = rep["clips"][0]
    # the figures exactly as the README prints them
    assert r["clip"] == name and (r["keys_kept"], r["frames"]) == (int(kept), int(frames))
    assert (f"{r['ratio']:.2f}", f"{r['max_cm']:.4f}", f"{r['mean_cm']:.4f}", f"{r['p99_cm']:.4f}") == \
        (ratio, mx, mean, p99)
    if acl is not None:                                 # ACL's three-point figure, printed beside it
        assert f"{r['acl_max_cm']:.4f}" == acl
    assert r["bytes"] == int(nbytes) and rep["package_bytes"] == int(pkg_bytes)
    assert f"{rep['package_ratio']:.2f}" == pkg_ratio
    # issue 6's goal, the same run: at least ACL 2.1's 13.5:1 over the whole package, within ACL's
    # own 0.018 cm by ACL's three-point figure
    assert rep["package_ratio"] >= 13.5 and r.get("acl_max_cm", r["max_cm"]) <= 0.018
    # ... and what the file holds: the CLPZ chunk's length in the TOC, the file's size
    data = out.read_bytes()
    toc = toc_entries(data)
    assert toc[("CLPZ", name)][1] == int(nbytes) and len(data) == int(pkg_bytes)
    a = load(src_path)
    raw = RAW_BYTES_PER_JOINT_FRAME * a.skeleton.num_joints * a.clips[0].num_frames
    assert f"{raw / int(nbytes):.2f}" == ratio and f"{raw / len(data):.2f}" == pkg_ratio
    # the error of the clip read back from the file (not the encoder's report) is the README's max;
    # the package is in metres (compress normalizes, --unit-cm tells the file's unit), so the reference
    # is the file's own numbers times unit / 100 (BVH is +Y up: a scale only)
    unit = float(args[args.index("--unit-cm") + 1])
    pkg = load_package(out)
    assert pkg.meta["unit_cm"] == 100.0 and pkg.meta["original_units"]["unit_cm"] == unit
    k = unit / 100.0
    sk, c = a.skeleton, a.clips[0]

    def world64(T, R, S):                       # float64 FK (float32 FK in metres is ~2e-5 cm off)
        T, R, S = (np.asarray(x, np.float64) for x in (T, R, S))
        W = np.zeros(T.shape[:2] + (4, 4))
        for j, p in enumerate(sk.parents.tolist()):
            L = trs_to_mat(T[:, j], R[:, j] / np.linalg.norm(R[:, j], axis=-1, keepdims=True), S[:, j])
            W[:, j] = L if p < 0 else W[:, p] @ L
        return W
    # the raw clip in metres as a float32 package holds it: the file's translations times k, rounded
    # to float32 (that rounding alone is up to 2.4e-5 cm on the root's 4 m of travel)
    wr = world64((c.translations.astype(np.float64) * k).astype(np.float32), c.rotations, c.scales)
    wl = world64(*pkg.clips[0].sample(c.frame_times(), loop=False))
    # the shell-ball bound from its definition (docs/compression.md): |Δt| + ‖ΔA‖₂ · 3 cm, in cm
    d = wr - wl
    bound = (np.linalg.norm(d[..., :3, 3], axis=-1) + np.linalg.norm(d[..., :3, :3], ord=2, axis=(-2, -1)) * 0.03) * 100
    # within the budget up to the float32 arithmetic the encoder measures with: two float32 steps of
    # the largest world coordinate (2.8 m from the origin on this clip: 6.7e-5 cm; the old 1e-3
    # relative slack, 1e-5 cm, was below one step: this float64 evaluation finds the file-unit
    # package 1.06e-5 cm over it too, the metre one 3.1e-5 cm)
    ulp_cm = 2 * np.finfo(np.float32).eps * np.abs(wr[..., :3, 3]).max() * 100
    assert f"{bound.max():.4f}" == mx and bound.max() <= float(args[args.index("--max-error") + 1]) + ulp_cm


def test_report_and_info_bytes_are_the_chunk_sizes(tmp_path, capsys):
    """`compress --json` and `info --json` byte counts are the CLPZ chunks' lengths in the file."""
    out = tmp_path / "z.spu"
    capsys.readouterr()
    assert main(["compress", "-t", "0.5", "--max-error", "1", "-o", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    data = out.read_bytes()
    toc = toc_entries(data)
    assert rep["package_bytes"] == len(data)
    assert len(rep["clips"]) == 4
    for r in rep["clips"]:
        assert r["bytes"] == toc[("CLPZ", r["clip"])][1]
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for c in info["clips"]:
        z = c["compressed"]
        assert z["bytes"] == toc[("CLPZ", c["name"])][1]
        assert z["ratio"] == pytest.approx(RAW_BYTES_PER_JOINT_FRAME * info["joints"] * c["frames"] / z["bytes"], abs=1e-3)
