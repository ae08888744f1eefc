"""Shared by the benchmarks: best-of timing, and writing one named section of bench/RESULTS.md
(replacing the old one)."""

from __future__ import annotations

import os
import platform
import re
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")


def best_of(fn, reps: int) -> tuple[float, object]:
    """(best wall time in seconds of ``reps`` calls of ``fn``, the last call's result)."""
    times, out = [], None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def machine() -> str:
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {sys.version.split()[0]}"


def write_section(name: str, body: str, command: str) -> None:
    """Replace (or append) the section ``## name`` of RESULTS.md with ``body`` and its command."""
    text = RESULTS.read_text() if RESULTS.exists() else "# Benchmark results\n\nEach section says the command that made it.\n"
    section = f"## {name}\n\nCommand: `{command}` ({machine()})\n\n{body.strip()}\n\n"
    pattern = re.compile(rf"^## {re.escape(name)}\n.*?(?=^## |\Z)", re.S | re.M)
    text = pattern.sub(lambda _: section, text) if pattern.search(text) else text.rstrip() + "\n\n" + section
    RESULTS.write_text(text)
    print(body)
