"""``dataset_fk``: batched forward kinematics over a mocap dataset (Numba, NumPy, PyTorch)."""
from __future__ import annotations


from ..runtime import pose_to_world
from ..synthetic import synthetic_skeleton, synthetic_clips
from .timing import _best, _row
from .compression import _shared_bvh


def dataset_fk_rows(quick=False):
    """FK over a padded dataset batch (clips, frames, joints): skelanim's NumPy reference, the Numba
    kernel, and skelanim.tensor on torch CPU (and CUDA when present, synchronized), float32.
    ``characters`` = frames in the batch; ``frames_per_s`` = frames / time. The batch is the real
    cmu_01_01 clip cut into 8 clips when the shared assets are present, else synthetic-67."""
    from ..runtime import Pose
    src = _shared_bvh()
    if src is not None:
        from ..offline.bvh import load_bvh
        a = load_bvh(src)
        sk, c = a.skeleton, a.clip()
        label = "cmu_01_01"
    else:
        sk = synthetic_skeleton()
        c = synthetic_clips(sk, 1, 2752)[0]
        label = "synthetic-67"
    C, F = (2, 120) if quick else (8, 340)
    n = C * F
    T = c.translations[:n].reshape(C, F, -1, 3)
    R = c.rotations[:n].reshape(C, F, -1, 4)
    S = c.scales[:n].reshape(C, F, -1, 3)
    pose = Pose(T, R, S)
    J = sk.num_joints
    rows = []

    def add(backend, sec):
        r = _row("dataset_fk", backend, n, J, 0, sec)
        r["frames_per_s"] = round(n / sec)
        r["source"] = f"{label}, {C} clips x {F} frames"
        rows.append(r)

    add("numba", _best(lambda: pose_to_world(sk, pose)))
    add("numpy", _best(lambda: pose_to_world(sk, pose, backend="numpy")))
    try:
        import torch
        from .. import tensor as st
    except Exception:
        return rows
    devs = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)                   # one thread, as the Numba kernel
    try:
        _torch_fk_rows(torch, st, sk, T, R, S, devs, add)
    finally:
        torch.set_num_threads(threads)
    return rows


def _torch_fk_rows(torch, st, sk, T, R, S, devs, add):
    for dev in devs:
        tT, tR, tS = (torch.as_tensor(x, device=dev) for x in (T, R, S))

        def run_fk():
            with torch.no_grad():
                st.fk(sk, tR, tT, tS)
            if dev == "cuda":
                torch.cuda.synchronize()
        add(f"torch-{dev}", _best(run_fk))

        def run_grad():
            r = tR.clone().requires_grad_(True)
            st.fk_positions(sk, r, tT, tS).sum().backward()
            if dev == "cuda":
                torch.cuda.synchronize()
        add(f"torch-{dev}+grad", _best(run_grad))
