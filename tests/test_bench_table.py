"""``skelanim bench``'s table: memory rows show what they measured (kind, bytes per joint per
second), and rows where a time per joint means nothing (reading or writing a whole file) print none,
their JSON field null."""
import json

import numpy as np
import pytest

from conftest import patch_bench
from skelanim import bench


def _table(rows):
    lines = bench.format_table(rows).splitlines()
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    return [dict(zip(head, (c.strip() for c in ln.strip("|").split("|")))) for ln in lines[2:]]


def test_memory_rows_are_filled_in_the_table(builtin, monkeypatch):
    patch_bench(monkeypatch, "_shared_bvh", lambda: None)        # the built-in walk only: fast
    rows = bench.memory_rows(builtin)
    walk = builtin.clip("walk")
    J = builtin.skeleton.num_joints
    dense = (walk.translations.nbytes + walk.rotations.nbytes + walk.scales.nbytes) / (J * walk.duration)
    table = _table(rows)
    assert [t["stage"] for t in table] == ["memory (dense)", "memory (compressed)", "memory (sampler_state)"]
    for t in table:
        assert float(t["bytes_per_joint_second"]) > 0, t
    assert float(table[0]["bytes_per_joint_second"]) == round(dense, 1)   # the clip's own float32 arrays
    assert float(table[1]["bytes_per_joint_second"]) < float(table[0]["bytes_per_joint_second"])


def test_file_rows_print_no_time_per_joint(monkeypatch, tmp_path):
    patch_bench(monkeypatch, "_best", lambda fn, **kw: (fn(), 0.002)[1])   # one run each, 2 ms
    rows = bench.io_rows(quick=True)
    if not rows:
        pytest.skip("the shared BVH asset is missing")
    table = _table(rows)
    assert {t["stage"] for t in table} >= {"import_bvh", "convert_bvh", "load_package", "open_package_toc"}
    for t in table:
        assert t["ms_per_frame"] == "2.0" and t["ns_per_joint"] == "" and t["ns_per_vertex"] == "", t
    for r in json.loads(bench.to_json(rows)):
        assert "ns_per_joint" in r and r["ns_per_joint"] is None, r
    # a stage where it does mean something keeps it
    r = bench._row("sample", "cpu", 10, 20, 0, 1e-3)
    assert _table([r])[0]["ns_per_joint"] == str(np.round(1e-3 * 1e9 / 200, 2))


def test_interleaved_thread_counts_come_in_settled_blocks():
    """Each timed call follows a call at its own thread count (the data in that count's caches):
    after the warm-up, the counts come in runs of 1 settling call + ``block`` timed calls."""
    from skelanim.bench import timing
    from skelanim.threads import get_threads
    seen = []
    res = timing._interleaved(lambda: seen.append(get_threads()), (1, 2), rounds=2, budget_s=0, block=3)
    assert set(res) == {1, 2}
    body = seen[2:]                                    # after one warm-up call per count
    runs = [len(list(g)) for _, g in __import__("itertools").groupby(body)]
    assert runs and all(r == 4 for r in runs), runs
    seen.clear()
    timing._interleaved(lambda: seen.append(get_threads()), (1, 2), rounds=2, budget_s=0, block=1)
    assert seen[2:6] == [1, 2, 1, 2]                   # block=1: call by call, nothing untimed
