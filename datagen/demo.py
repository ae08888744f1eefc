"""`make demo`: the embedded default end to end.

Until the pair pipeline lands this wraps the embedded test mesh (a capsule figure) and says so.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def main(out: str = "out/demo") -> int:
    import trimesh

    from .wrap import capsule_figure, wrap_mesh

    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    v, f = capsule_figure()
    res = wrap_mesh(v, f)
    path = out_dir / "capsule_figure_wrap.ply"
    trimesh.Trimesh(res.vertices, res.faces, process=False).export(path)
    print("demo: the shard pipeline is not built yet; wrapped the embedded capsule figure instead")
    print(f"demo: {len(f)} faces in, {len(res.faces)} faces out, {res.seconds:.3f} s -> {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
