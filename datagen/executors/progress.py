"""Progress bar (tqdm, over pairs, with rate and ETA), per-shard log lines, the final summary."""

from __future__ import annotations

import sys
import threading
from collections import Counter
from pathlib import Path


class Progress:
    """Counts finished shards' pairs plus the pairs in flight, read from the journals of the shards
    in flight only (``shard_started`` to ``shard_done``: a few, whatever the plan's size)."""

    def __init__(self, total: int, quiet: bool):
        self.journals: dict[str, Path] = {}  # shard in flight -> its journal
        self.quiet, self.done = quiet, 0
        self.bar = None
        if not quiet and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="pair", dynamic_ncols=True)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        if self.bar is not None:
            self._thread.start()

    def _in_flight(self) -> int:
        """Pairs started by the current attempt of every shard in flight."""
        n = 0
        for j in list(self.journals.values()):
            try:
                text = j.read_text()
            except OSError:
                continue
            n += text[text.rfind("\nattempt ") + 1:].count("\npair ")
        return n

    def _poll(self) -> None:
        while not self._stop.wait(0.5):
            self.bar.n = self.done + self._in_flight()
            self.bar.refresh()

    def shard_started(self, task) -> None:
        """``task``: a ShardTask whose babysitter starts (or that an engine submits)."""
        from .base import journal_file

        self.journals[task.name] = journal_file(task)

    def skipped(self, results) -> None:
        """``results``: ShardResults of the shards complete before the build, said in one line."""
        self.done += sum(r.rows + len(r.failures) for r in results)
        if results and not self.quiet:
            msg = f"{len(results)} shards complete already ({sum(r.rows for r in results)} pairs), skipped"
            (self.bar.write(msg) if self.bar is not None else print(msg, file=sys.stderr))
        if self.bar is not None:
            self.bar.n = self.done
            self.bar.refresh()

    def shard_done(self, r) -> None:
        """``r``: a ShardResult, or a ShardError (reported by the build at its end)."""
        self.journals.pop(r.name, None)
        if not hasattr(r, "rows"):
            return
        self.done += r.rows + len(r.failures)
        if not self.quiet:
            state = "complete, skipped" if r.skipped else f"{r.bytes / 2**20:.1f} MiB"
            msg = f"shard {r.name}: {r.rows} pairs, {len(r.failures)} failed ({state})"
            (self.bar.write(msg) if self.bar is not None else print(msg, file=sys.stderr))
        if self.bar is not None:
            self.bar.n = self.done
            self.bar.refresh()

    def close(self) -> None:
        self._stop.set()
        if self.bar is not None:
            self._thread.join()
            self.bar.close()


def summary_table(results, plan) -> str:
    built = sum(r.rows for r in results)
    fails = Counter(f["stage"] for r in results for f in r.failures)
    secs: Counter = Counter()
    for r in results:
        secs.update(r.seconds)
    fresh = sum(r.rows for r in results if not r.skipped) or 1
    lines = ["", "build summary", f"  pairs built      {built}", f"  pairs failed     {sum(fails.values())}"]
    for stage, n in sorted(fails.items()):
        lines.append(f"    {stage:<14} {n}")
    lines.append(f"  bytes written    {sum(r.bytes for r in results) / 2**20:.1f} MiB in {len(results)} shards "
                 f"({sum(r.skipped for r in results)} already complete)")
    if secs:
        lines.append("  seconds per pair by stage (pairs built this run)")
        for stage, s in sorted(secs.items(), key=lambda kv: -kv[1]):
            lines.append(f"    {stage:<14} {s / fresh:.3f}")
    return "\n".join(lines)
