"""Bounded fuzzing in CI (issue 11): structure-aware mutations of real glTF / GLB JSON (counts,
offsets, indices, types), GLB containers, BVH text and .spu packages. Every outcome must be success
or a clean SkelanimError naming the file: no other exception, no hang. Derandomized, so CI is
reproducible; ``tools/fuzz.py --minutes N`` explores further, through every command."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from _hostile_files import (tiny_gltf, gltf_bytes, glb_bytes, tiny_bvh, mutate_json, mutate_bytes,
                            mutate_bvh, mutate_spu)
from conftest import ASSETS
from test_hostile import deadline
from skelanim.errors import SkelanimError
from skelanim.io import load

FUZZ = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck))


def _seeds_gltf():
    """(doc, bin) pairs: the tiny synthetic one, and SimpleSkin / RiggedSimple from the shared assets."""
    out = [tiny_gltf()]
    from skelanim.offline.gltf_checks import check_gltf
    for name in ("gltf/SimpleSkin.gltf", "gltf/RiggedSimple.gltf", "gltf/Fox.glb"):
        p = ASSETS / name
        if p.exists():
            g = check_gltf(p)
            doc = g.doc
            for b in doc.get("buffers", []):
                b.pop("uri", None)
            data = b"".join(g.buffers) if len(g.buffers) == 1 else None
            if data is not None:
                out.append((doc, data))
    return out


SEEDS = _seeds_gltf()


def _check(path):
    """Load ``path``: success or a clean SkelanimError naming it; anything else fails the test."""
    with deadline(60), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            asset = load(path)
        except SkelanimError as e:
            assert e.path is not None and str(e).startswith(str(path)), str(e)
            return "error"
    assert asset.skeleton.num_joints >= 1
    return "ok"


@FUZZ
@given(seed=st.integers(0, len(SEEDS) - 1), rnd=st.randoms(use_true_random=False), glb=st.booleans())
def test_fuzz_gltf_json(tmp_path_factory, seed, rnd, glb):
    doc, data = SEEDS[seed]
    doc = mutate_json(doc, rnd)
    d = tmp_path_factory.mktemp("g")
    p = d / ("a.glb" if glb else "a.gltf")
    try:
        p.write_bytes(glb_bytes(doc, data) if glb else gltf_bytes(doc, data))
    except (TypeError, ValueError):       # the mutation made the dict unserializable
        return
    _check(p)


@FUZZ
@given(rnd=st.randoms(use_true_random=False))
def test_fuzz_glb_container(tmp_path_factory, rnd):
    doc, data = SEEDS[0]
    p = tmp_path_factory.mktemp("b") / "a.glb"
    p.write_bytes(mutate_bytes(glb_bytes(doc, data), rnd, hot=28))
    _check(p)


@FUZZ
@given(rnd=st.randoms(use_true_random=False))
def test_fuzz_bvh_text(tmp_path_factory, rnd):
    p = tmp_path_factory.mktemp("v") / "a.bvh"
    p.write_text(mutate_bvh(tiny_bvh(), rnd))
    _check(p)


@pytest.fixture(scope="module")
def tiny_package(tmp_path_factory):
    from skelanim.package.assets import save_package
    d = tmp_path_factory.mktemp("spu")
    src = d / "t.gltf"
    src.write_bytes(gltf_bytes(*tiny_gltf()))
    out = d / "t.spu"
    save_package(load(src), out)
    return out.read_bytes()


@FUZZ
@given(rnd=st.randoms(use_true_random=False))
def test_fuzz_package(tmp_path_factory, tiny_package, rnd):
    data, _ = mutate_spu(tiny_package, rnd)
    p = tmp_path_factory.mktemp("s") / "a.spu"
    p.write_bytes(data)
    _check(p)


def test_fuzz_tool_runs_and_counts_outcomes(tmp_path):
    """tools/fuzz.py (the long campaign) stays runnable: a few forked runs, a JSON summary."""
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "tools" / "fuzz.py"), "--runs", "4", "--seed", "3",
                        "--out", str(tmp_path), "--json"], capture_output=True, text=True, timeout=600)
    summary = json.loads(r.stdout)
    assert summary["runs"] == 4 and sum(summary["outcomes"].values()) == 4, r.stderr
    assert r.returncode == (1 if any(summary["outcomes"][k] for k in ("traceback", "crash", "hang", "memory",
                                                                      "garbage accepted")) else 0)
