"""Code layout, structurally: no import cycles among skelanim's modules, the offline importers in
modules one can read in one sitting, and every name that moved when the long ones were split still
importable from where it was."""
import ast
import importlib
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "skelanim"
MAX_OFFLINE_LINES = 450


def _modules():
    mods = {}
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts)
        mods[name[:-len(".__init__")] if name.endswith(".__init__") else name] = p
    assert len(mods) > 50, f"{PKG}: the package's modules were not found"
    return mods


def _imports(name, path, mods):
    """skelanim modules ``name`` imports anywhere in its file (lazy imports in functions too)."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.ImportFrom):
            base = n.module or ""
            if n.level:
                parts = pkg.split(".")
                base = ".".join(parts[:len(parts) - (n.level - 1)] + ([n.module] if n.module else []))
            for a in n.names:
                if f"{base}.{a.name}" in mods:
                    out.add(f"{base}.{a.name}")
                elif base in mods and base != name:
                    out.add(base)
        elif isinstance(n, ast.Import):
            out.update(a.name for a in n.names if a.name in mods)
    return out


def test_no_import_cycles():
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    # a package imports its own submodules (re-exports); a submodule importing its package's
    # __init__ is the cycle that breaks at import time, so edges into a parent package count too
    state, cycles = {}, []

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])
    assert not cycles, cycles[:5]


def test_offline_modules_are_readable_in_one_sitting():
    files = list((PKG / "offline").glob("*.py")) + list((PKG / "bench").glob("*.py"))
    assert len(files) > 18, PKG
    long = {p.name: n for p in files if (n := len(p.read_text().splitlines())) > MAX_OFFLINE_LINES}
    assert not long, long


SAMPLER_MODULES = ("_sampler", "_intrinsics", "_bit_reads", "_dequantize", "_key_search", "_per_track",
                   "_rotation_blocks", "_packed_kernel")


def test_packed_sampler_modules_are_readable_in_one_sitting():
    files = [PKG / "compress" / f"{m}.py" for m in SAMPLER_MODULES]
    assert all(p.exists() for p in files), [p.name for p in files if not p.exists()]
    long = {p.name: n for p in files if (n := len(p.read_text().splitlines())) > MAX_OFFLINE_LINES}
    assert not long, long


ENCODER_MODULES = ("codec", "keyframes", "plan", "budget_search", "_search", "_trial_kernels", "_ranges")


def test_encoder_modules_are_readable_in_one_sitting():
    files = [PKG / "compress" / f"{m}.py" for m in ENCODER_MODULES]
    assert all(p.exists() for p in files), [p.name for p in files if not p.exists()]
    long = {p.name: n for p in files if (n := len(p.read_text().splitlines())) > MAX_OFFLINE_LINES}
    assert not long, long


MOVED = {
    "skelanim.offline.gltf_checks": ["GltfFile", "check_gltf", "check_document", "parse_glb", "resolve_uri",
                                     "allowed_dirs", "read_accessor", "MAX_FILE_BYTES", "MAX_ZERO_ACCESSOR_BYTES",
                                     "ENV_ALLOW", "COMPONENT_DTYPE", "NUM_COMPONENTS", "ATTRIBUTE_FORMATS",
                                     "OUTPUT_FORMATS", "GLB_MAGIC", "_Fail", "_load_buffers", "_parse_json"],
    "skelanim.offline.gltf": ["load_gltf", "CURVE_TOLERANCE", "_channels", "_hierarchy",
                              "_node_trs", "_material", "_image", "_triangles", "_topo"],
    "skelanim.offline._fbx_worker": ["main", "do_import", "do_reference", "SceneInfo", "keep", "KEEP", "resample",
                                     "Evaluator", "user_curves", "mesh_parts", "fan_corners", "texture_entry",
                                     "STEP_EPS", "node_names"],
    # the packed sampler, split by concept (_intrinsics, _bit_reads, _dequantize, _key_search,
    # _per_track, _rotation_blocks, _packed_kernel)
    "skelanim.compress._sampler": ["PackedTables", "sample_packed", "sample_packed_par", "DROP_W", "SMALLEST_THREE",
                                   "SEGMENT_LARGEST", "LANE_BITS", "LANES", "WIDE", "PAD", "INV255", "INV_LEVELS",
                                   "HALF", "OTHERS", "ONE", "NEAR", "_load_u64", "_get", "_set", "_copy4", "_word",
                                   "_bits", "_q3", "_ranges", "_key", "_quat", "_largest", "_vectors", "_keys_vec",
                                   "_keys_vec_cross", "_sel", "_slerp_vec", "_rotations_general", "_read_keys",
                                   "_read_keys_cross", "_fixed", "_find_key", "_last_at_most", "_stream", "_padded"],
    # the encoder, split by concept (keyframes, plan, budget_search; the evaluator's _trial_kernels)
    "skelanim.compress.codec": ["compress_clip", "compress_asset", "raw_bytes", "probe_times", "error_between_keys",
                                "xiao_keys", "xiao_keys_reference", "keyed_clip", "_bone_vectors", "_Analysis",
                                "_Plan", "_rotation_layout", "_Search", "_segment_of_frames", "SEGMENT", "IDENTITY",
                                "SQRT3", "SEED_STEP", "SEEDED", "SEEDED_STEPS", "SEEDED_TOL", "OTHERS"],
    "skelanim.compress._search": ["Evaluator", "PARALLEL_WORK", "_pick", "INV255", "INV_LEVELS", "OTHERS", "ONE",
                                  "_quantize", "_dequant", "_decode_key", "_decode_segment", "_decode_track_segment",
                                  "decode_segments_par", "decode_segments_one", "decode_track_one", "frame_coords",
                                  "compose", "_passes", "_segment_all", "_segment_inc", "eval_inc_par",
                                  "eval_inc_one", "_segment_sub", "commit_subtree_one", "eval_all_one",
                                  "eval_subtree_par", "eval_subtree_one", "max_reach"],
    "skelanim.runtime._numba_kernels": ["pose_to_world", "pose_to_world_f64", "pose_to_world_inherit", "local_to_world",
                                        "affine_mul", "affine16", "rot_scale3x3", "store_world", "empty64", "QUADS",
                                        "WORLD_GROUP", "_world_rows", "_chain", "_world_group", "_local3x4", "ONE", "ZERO",
                                        "frame", "sample", "blend", "blend_layers", "coord1", "_slerp"],
    "skelanim.bench": ["run", "cpu_rows", "skin_rows", "key_search_rows", "morph_rows", "layer_rows", "compressed_rows",
                       "compress_rows", "memory_rows", "cold_start_rows", "startup_rows", "io_rows", "dataset_fk_rows",
                       "format_table", "to_json", "machine", "ANCHORS", "synthetic_skeleton", "synthetic_clips",
                       "_row", "_rows_threads", "_interleaved", "_best", "_ROUNDS", "_thread_counts", "_anchor",
                       "_shared_bvh", "_walk_cases"],
}


@pytest.mark.parametrize("module", sorted(MOVED))
def test_moved_names_are_still_importable_from_where_they_were(module):
    m = importlib.import_module(module)
    missing = [n for n in MOVED[module] if not hasattr(m, n)]
    assert not missing, missing
