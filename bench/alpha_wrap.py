"""cgal_wrap.alpha_wrap vs pymeshlab's generate_alpha_wrap, side by side in one run.

Same meshes, same percentages (alpha 2 %, offset 0.1 % of the bbox diagonal), alternating,
median of 5, each timing including its array conversion; ours with its default oracle (the
project's BVH, ``oracle="bvh"``) and with CGAL's own (``oracle="aabb"``, what it used before). Peak memory of each is measured in a
fresh child process (ru_maxrss growth over the call). Thread scaling: 8 wraps on 2 threads vs
on 1 thread (proves the GIL is released).

    python bench/alpha_wrap.py
"""

from __future__ import annotations

import functools
import importlib.metadata
import os
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import write_section  # noqa: E402

XBOT = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "characters" / "Xbot.glb"
ALPHA, OFFSET = 0.02, 0.001


def meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from datagen.wrap import capsule_figure

    out = {"capsule figure": capsule_figure()}
    if XBOT.exists():
        try:
            from datagen.assets.loader import load_character

            c = load_character(XBOT)
            out["Xbot.glb rest"] = (c.vertices, c.faces)
        except ImportError:  # before the loader existed
            import trimesh

            m = trimesh.load(XBOT, force="mesh", process=False)
            out["Xbot.glb rest"] = (np.asarray(m.vertices), np.asarray(m.faces))
    return out


def ours(v, f, oracle: str = "bvh"):
    from cgal_wrap import alpha_wrap

    return alpha_wrap(v, f, ALPHA, OFFSET, oracle=oracle)


def meshlab(v, f):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(v, np.float64), np.asarray(f, np.int32)))
    ms.generate_alpha_wrap(alpha=pymeshlab.PercentageValue(100 * ALPHA),
                           offset=pymeshlab.PercentageValue(100 * OFFSET))
    m = ms.current_mesh()
    return m.vertex_matrix(), m.face_matrix()


METHODS = {"cgal_wrap": ours, "cgal_wrap aabb": functools.partial(ours, oracle="aabb"), "pymeshlab": meshlab}
MAX_RATIO = 0.40  # ours vs pymeshlab's time (issue 28)


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_growth_mb(fn, *args) -> float:
    """Peak RSS growth (MB) during ``fn(*args)``, sampled every millisecond by a thread."""
    base, peak, done = rss_mb(), [0.0], threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], rss_mb())
            time.sleep(0.001)

    t = threading.Thread(target=sample)
    t.start()
    try:
        fn(*args)
    finally:
        done.set()
        t.join()
    return max(peak[0], rss_mb()) - base


def peak_mb(method: str, mesh: str) -> float:
    """Peak RSS growth of one call, in a fresh process (mesh loaded and libraries imported first)."""
    code = "\n".join([
        "import sys",
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})",
        "import alpha_wrap as b, cgal_wrap, pymeshlab",
        f"v, f = b.meshes()[{mesh!r}]",
        f"print(b.peak_growth_mb(b.METHODS[{method!r}], v, f))",
    ])
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(r.stdout.strip().splitlines()[-1])


def main() -> None:
    rows = []
    for name, (v, f) in meshes().items():
        times = {k: [] for k in METHODS}
        faces_out = {}
        for _ in range(5):  # alternate
            for k, fn in METHODS.items():
                t0 = time.perf_counter()
                out = fn(v, f)
                times[k].append(time.perf_counter() - t0)
                faces_out[k] = len(out[1])
        med = {k: statistics.median(t) for k, t in times.items()}
        mem = {k: peak_mb(k, name) for k in METHODS}
        # thread scaling: 8 wraps on 1 thread vs on a warm pool of 2 threads (median of 5)
        scal = []
        with ThreadPoolExecutor(2) as pool:
            list(pool.map(lambda _: ours(v, f), range(2)))
            for _ in range(5):
                t0 = time.perf_counter()
                for _ in range(8):
                    ours(v, f)
                t1 = time.perf_counter() - t0
                t0 = time.perf_counter()
                list(pool.map(lambda _: ours(v, f), range(8)))
                scal.append(t1 / (time.perf_counter() - t0))
        rows.append((name, len(f), med, faces_out, mem, statistics.median(scal)))

    import cgal_wrap

    body = [
        f"CGAL versions: cgal_wrap built with CGAL {cgal_wrap.CGAL_VERSION}; pymeshlab "
        f"{importlib.metadata.version('pymeshlab')} (bundles its own CGAL). alpha {ALPHA:g}, offset {OFFSET:g} "
        "of the bbox diagonal; median of 5 alternating runs, conversions included.",
        "",
        f"| mesh | faces in | cgal_wrap s | cgal_wrap aabb s | pymeshlab s | ratio (target <= {MAX_RATIO:g}) | "
        "aabb ratio | faces out (ours / aabb / meshlab) | peak MB (ours / aabb / meshlab) | "
        "2 threads vs 1 (target >= 1.7) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, nf, med, fo, mem, sc in rows:
        ratio = med["cgal_wrap"] / med["pymeshlab"]
        body.append(f"| {name} | {nf} | {med['cgal_wrap']:.3f} | {med['cgal_wrap aabb']:.3f} | {med['pymeshlab']:.3f} | "
                    f"{ratio:.2f}x {'met' if ratio <= MAX_RATIO else '**MISSED**'} | "
                    f"{med['cgal_wrap aabb'] / med['pymeshlab']:.2f}x | "
                    f"{fo['cgal_wrap']} / {fo['cgal_wrap aabb']} / {fo['pymeshlab']} | "
                    f"{mem['cgal_wrap']:.0f} / {mem['cgal_wrap aabb']:.0f} / {mem['pymeshlab']:.0f} | {sc:.2f}x |")
    write_section("alpha wrap", "\n".join(body), "python bench/alpha_wrap.py")


if __name__ == "__main__":
    main()
