"""`make bench`: run every benchmark in bench/ (each writes its section of bench/RESULTS.md)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
failed = []
for script in sorted(here.glob("*.py")):
    if script.name.startswith("_") or script.name == Path(__file__).name:
        continue
    print(f"== {script.name}", flush=True)
    if subprocess.run([sys.executable, str(script)]).returncode != 0:
        failed.append(script.name)
if failed:
    sys.exit(f"benchmarks failed: {', '.join(failed)}")
print(f"results: {here / 'RESULTS.md'}")
