"""Skinning throughput: LBS and DQS on Xbot (28k vertices, 4 influences), 1 and 64 poses at once,
numpy and torch CPU, next to the plain einsum LBS peer (smplx formulation), all on one thread.

    python bench/skinning.py [--repeats N]

Writes the "skinning" section of bench/RESULTS.md. Falls back to a synthetic 28k-vertex mesh
(and says so) when ../shared/realdata/characters/Xbot.glb cannot be loaded.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core for every contender
os.environ.setdefault("MKL_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _results import best_of, write_section  # noqa: E402

from datagen.assets.motion import Pose  # noqa: E402
from datagen.geometry import skinning as sk  # noqa: E402
from datagen.geometry.transforms import axis_angle_to_quat, quat_normalize, trs_to_matrix  # noqa: E402

XBOT = ROOT.parent / "shared" / "realdata" / "characters" / "Xbot.glb"


def load_rig(seed: int = 0):
    """(label, vertices (v, 3), joints (v, 4), weights (v, 4), pose -> skin mats function)."""
    rng = np.random.default_rng(seed)
    try:
        from datagen.assets.loader import load_character

        c = load_character(XBOT)

        def mats(p):
            q = axis_angle_to_quat(rng.normal(size=(p, c.n_joints, 3)), rng.uniform(0, np.pi / 4, (p, c.n_joints)))
            g = sk.character_pose_globals(c, Pose(q, np.zeros((p, 3))), rest="scene")
            return sk.skin_matrices(g, c.inverse_bind)  # (p, k, 4, 4)

        return f"Xbot.glb ({len(c.vertices)} vertices, {c.skin_joints.shape[1]} influences, {c.n_joints} joints)", \
            c.vertices, c.skin_joints, c.skin_weights, mats
    except Exception as e:  # benchmark still runs without ../shared
        v, k = 28374, 67
        verts = rng.normal(size=(v, 3))
        joints = rng.integers(0, k, size=(v, 4))
        weights = rng.random((v, 4))
        weights /= weights.sum(1, keepdims=True)

        def mats(p):
            return trs_to_matrix(rng.normal(size=(p, k, 3)), quat_normalize(rng.normal(size=(p, k, 4))), np.ones((p, k, 3)))

        return f"SYNTHETIC 28374-vertex mesh, 67 joints (Xbot.glb not loadable: {type(e).__name__}: {e})", \
            verts, joints, weights, mats


def best_time(fn, repeats: int) -> float:
    """Best wall time of ``repeats`` calls after one warm-up, seconds."""
    fn()
    return best_of(fn, repeats)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    label, verts, joints, weights, make_mats = load_rig()
    v = len(verts)
    rows = []
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        torch = None
    for p in (1, 64):
        mats = make_mats(p)
        peer = best_time(lambda: sk.lbs_einsum(verts, joints, weights, mats), max(1, args.repeats // 2))
        rows.append(("einsum LBS (peer)", "numpy f64", p, peer, peer))
        contenders = [
            ("LBS (cached operator)", "numpy f64", sk.LinearBlendSkinner(verts, joints, weights, mats.shape[1]), mats),
            ("DQS (cached operator)", "numpy f64", sk.DualQuaternionSkinner(verts, joints, weights, mats.shape[1]), mats),
        ]
        if torch is not None:
            for dt in (torch.float64, torch.float32):
                tv, tm = torch.tensor(verts, dtype=dt), torch.tensor(mats, dtype=dt)
                name = f"torch CPU {str(dt).split('.')[-1].replace('float', 'f')}"
                contenders.append(("LBS (cached operator)", name, sk.LinearBlendSkinner(tv, joints, weights, mats.shape[1]), tm))
                contenders.append(("DQS (cached operator)", name, sk.DualQuaternionSkinner(tv, joints, weights, mats.shape[1]), tm))
        for method, backend, op, m in contenders:
            if torch is not None and backend.startswith("torch"):
                with torch.no_grad():
                    t = best_time(lambda: op(m), args.repeats)
            else:
                t = best_time(lambda: op(m), args.repeats)
            rows.append((method, backend, p, t, peer))
        rows.append(("lbs() one call, operator built inside", "numpy f64", p,
                     best_time(lambda: sk.lbs(verts, joints, weights, mats), args.repeats), peer))
        rows.append(("dqs() one call, operator built inside", "numpy f64", p,
                     best_time(lambda: sk.dqs(verts, joints, weights, mats), args.repeats), peer))
    lines = [f"Mesh: {label}. One thread everywhere (OMP/MKL = 1, torch.set_num_threads(1)); best of "
             f"{args.repeats} calls. Speedup = einsum peer time / this time, same pose count.", "",
             "| method | backend | poses | ms / call | ms / pose | vertex-poses / s | speedup vs einsum |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for method, backend, p, t, peer in rows:
        lines.append(f"| {method} | {backend} | {p} | {1e3 * t:.2f} | {1e3 * t / p:.3f} | {v * p / t:.3g} | "
                     f"{peer / t:.1f}x |")
    lines += ["", "Targets (issue 4): LBS >= 5x the einsum peer for 1 and 64 poses; DQS time <= 3x the peer's "
              "(speedup >= 0.33x)."]
    write_section("skinning", "\n".join(lines), "python bench/skinning.py")


if __name__ == "__main__":
    main()
