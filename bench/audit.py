"""Cost of the alpha-wrap defect audit next to the alpha wrap it audits (issue 8: <= 1x).

For each character (a procedural one, and ../shared/realdata Xbot.glb via
``datagen.assets.loader.load_character`` when present), posed at rest and with a synthetic
"arms forward and crossed" pose: the alpha-wrap seconds (paper parameters), the source audit
seconds (``metrics.audit_source``: validity, fused/bridged areas, bone pairs, Hausdorff), and
the target audit seconds of one pair (``metrics.audit_target`` against 4096 anchors; anchor
covering radius included). Median of ``REPEAT`` runs each. A character with hidden faces at the
bind pose (Xbot) is audited on its outer surface (issue 16: the outer test of the posed mesh on
the far points, included in the audit seconds), as ``datagen audit`` does; "fused all" is the
all-surface figure.

Usage: ``python bench/audit.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._results import write_section  # noqa: E402
from datagen.audit import metrics as M  # noqa: E402
from datagen.geometry import fps, sampling  # noqa: E402
from datagen.pair import Skinner  # noqa: E402
from datagen.poses import identity_pose  # noqa: E402
from datagen.wrap import wrap_mesh  # noqa: E402

XBOT = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "characters" / "Xbot.glb"
REPEAT = 3


def _median_seconds(fn, repeat=REPEAT):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def _forward_pose(c):
    """Upper arms rotated forward and inward (hands toward the chest) where Mixamo-named."""
    from datagen.geometry.transforms import axis_angle_to_quat

    pose = identity_pose(c.n_joints)
    rot = c.bind_global[:, :3, :3] / np.linalg.norm(c.bind_global[:, :3, :3], axis=1, keepdims=True)
    for j, name in enumerate(c.joint_names):
        short = name.rsplit(":", 1)[-1]
        if short in ("LeftForeArm", "RightForeArm"):
            axis = np.array([0.0, 1.0, 0.0]) * (1 if short.startswith("Left") else -1)
            pose.rotations[0, j] = axis_angle_to_quat(rot[j].T @ axis, np.radians(-80.0))
    return pose


def bench_character(label, c):
    rows = []
    sk = Skinner(c, "lbs")
    outer = bool(sk.hidden_faces().any())  # as datagen audit decides
    for pname, pose in (("rest", identity_pose(c.n_joints)), ("forearms in", _forward_pose(c))):
        v = sk.vertices(sk.globals(pose))[0]
        t_wrap, w = _median_seconds(lambda: wrap_mesh(v, c.faces))
        tau = M.audit_tau(v, 0.001)
        t_src, a = _median_seconds(lambda: M.audit_source(v, c.faces, w.vertices, w.faces, c.skin_joints,
                                                          c.skin_weights, c.parents, c.joint_names, tau,
                                                          c.unit_meters, outer))
        rng = np.random.default_rng(0)
        pts, _, _, _ = sampling.sample_surface(w.vertices, w.faces, 32768, rng)
        anchors = pts[fps.farthest_point_sampling(pts, 4096, 0)]
        dist = np.linspace(3 * tau, tau, 512)

        def target():
            r_cov = M.covering_radius(pts, anchors)
            return M.audit_target(v, c.faces, anchors, dist, tau, r_cov, c.unit_meters, outer)

        t_tgt, ta = _median_seconds(target)
        m = a.metrics
        rows.append(f"| {label} | {pname} | {len(c.faces)} | {len(w.faces)} | {t_wrap:.3f} | {t_src:.3f} | "
                    f"{t_src / t_wrap:.2f} | {t_tgt:.3f} | {t_tgt / t_wrap:.2f} | {'yes' if outer else 'no'} | "
                    f"{m['fused_area_cm2']:.0f} | {m['fused_all_area_cm2']:.0f} | "
                    f"{m['bridged_area_cm2']:.0f} | {m['n_fused_pairs']} | {ta.metrics['exposed_area_cm2']:.0f} | "
                    f"{ta.metrics['exposed_all_area_cm2']:.0f} |")
        print(rows[-1], flush=True)
    return rows


def main() -> int:
    from datagen.assets.procedural import generate_character

    rows = bench_character("procedural proc_0", generate_character(0))
    if XBOT.exists():
        from datagen.assets.loader import load_character

        rows += bench_character("Xbot.glb", load_character(XBOT))
    else:
        rows.append("| Xbot.glb | (absent: ../shared/realdata not here) | | | | | | | | | | | | | | |")
    table = "\n".join([
        "Alpha wrap (alpha 0.02, offset 0.001 relative) vs the audit of its source and of one target "
        f"(median of {REPEAT}; tau = 5 x offset). Outer only: the character has hidden faces at the bind pose, "
        "its fused and exposed areas count outer surface (the 'all' columns include the hidden surface).",
        "",
        "| character | pose | clean faces | wrap faces | wrap s | source audit s | source / wrap | "
        "target audit s | target / wrap | outer only | fused cm² | fused all cm² | bridged cm² | fused pairs | "
        "exposed cm² | exposed all cm² |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|",
        *rows])
    write_section("audit", table, "python bench/audit.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
