"""``make demo``: the embedded default end to end.

Builds ``manifests/demo.toml`` (procedural characters and clips the project generates itself)
into ``out/demo/shards``, validates it, writes the alpha-wrap audit to ``out/demo/audit``, and
prints where everything is and how big it is.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .cli import main as cli

ROOT = Path(__file__).resolve().parents[1]


def _size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(out: str = "out/demo", jobs: str = "2") -> int:
    out_dir = Path(out)
    shards = out_dir / "shards"
    manifest = str(ROOT / "manifests" / "demo.toml")
    rc = cli(["build", manifest, "--out", str(shards), "--jobs", jobs])
    if rc not in (0, 3):
        return rc
    if cli(["validate", str(shards)]) != 0:
        print("demo: validation failed", file=sys.stderr)
        return 1
    audit_rc = cli(["audit", str(shards), "--out", str(out_dir / "audit")])
    n = sum(1 for _ in shards.rglob("shard-*.parquet"))
    print(f"demo: {n} shards, {_size(shards) / 2**20:.1f} MiB, validated -> {shards}")
    if audit_rc == 0:
        print(f"demo: audit report -> {out_dir / 'audit' / 'report.html'}")
    return rc if audit_rc == 0 else audit_rc


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
