"""The package runs with its runtime dependencies alone: the wheel, installed with no extras into
a fresh virtual environment, generates assets, builds, validates and audits a small manifest.

The environment (runtime dependencies at their locked versions; under ``make test-latest``,
which sets ``DATAGEN_TEST_LATEST=1``, the newest allowed) is cached per lock and pyproject hash
under ``build/``; the wheel is rebuilt each run (the CMake build folder is shared with the
editable install, so only changed sources compile) and reinstalled without dependencies.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEV_ONLY = ("pytest", "pymeshlab", "torch", "dask", "datasets", "polars", "duckdb", "bvhio")

MANIFEST = """
[dataset]
name = "noextras"
seed = 3
[characters]
procedural = { count = 1, seed = 0 }
[motions]
procedural = true
[splits.test]
characters = "rest"
motions = { last = 1 }
max_sources = 1
[pairs]
targets_per_source = 2
source_frames = { mode = "stride", count = 1, stride = 10, start = 5 }
[geometry]
n_points = 1024
n_anchors = 128
n_completion = 32
[shards]
pairs_per_shard = 4
"""


def _run(cmd, cwd, env=None, timeout=900) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} exited {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def runtime_venv(tmp_path_factory) -> Path:
    """A venv with the wheel and the locked runtime dependencies only (no extras)."""
    lock = ROOT / "requirements.lock"
    latest = os.environ.get("DATAGEN_TEST_LATEST") == "1"
    key = hashlib.sha256(lock.read_bytes() + (ROOT / "pyproject.toml").read_bytes()).hexdigest()[:16]
    env_dir = ROOT / "build" / f"noextras-venv-{'latest-' if latest else ''}{key}"
    py = env_dir / "bin" / "python"
    wheels = tmp_path_factory.mktemp("wheel")
    # the wheel, with the locked build tools of the test's own environment
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(ROOT)],
         cwd=ROOT)
    (wheel,) = wheels.glob("datagen-*.whl")
    constraints = wheels / "constraints.txt"
    constraints.write_text("".join(line for line in lock.read_text().splitlines(True) if not line.startswith("torch==")))
    if not (env_dir / ".complete").exists():
        venv.create(env_dir, with_pip=True, clear=True)
        _run([py, "-m", "pip", "install", "-q", str(wheel), *([] if latest else ["-c", str(constraints)])], cwd=wheels)
        (env_dir / ".complete").write_text(key)
    _run([py, "-m", "pip", "install", "-q", "--force-reinstall", "--no-deps", str(wheel)], cwd=wheels)
    return env_dir


def test_wheel_runs_without_extras(runtime_venv, tmp_path):
    py, exe = runtime_venv / "bin" / "python", runtime_venv / "bin" / "datagen"
    # nothing of the dev extras leaked in; the package imports from the wheel, not the checkout
    probe = ("import importlib.util as u, datagen, cgal_wrap, datagen._stream_copy; "
             f"print(datagen.__file__); print([m for m in {DEV_ONLY!r} if u.find_spec(m)])")
    out = _run([py, "-c", probe], cwd=tmp_path).splitlines()
    assert str(runtime_venv) in out[0] and out[1] == "[]", out
    env = dict(os.environ, DATAGEN_CACHE=str(tmp_path / "cache"))
    env.pop("PYTHONPATH", None)
    _run([exe, "assets", "--out", str(tmp_path / "assets"), "--characters", "1", "--seed", "0"], tmp_path, env)
    assert list((tmp_path / "assets").rglob("*.glb")) and list((tmp_path / "assets").rglob("*.bvh"))
    (tmp_path / "m.toml").write_text(MANIFEST)
    _run([exe, "plan", "m.toml"], tmp_path, env)
    _run([exe, "build", "m.toml", "--out", "out", "--quiet"], tmp_path, env)
    _run([exe, "validate", "out"], tmp_path, env)
    _run([exe, "audit", "out", "--out", "audit"], tmp_path, env)
    assert (tmp_path / "audit" / "report.html").stat().st_size > 0 and (tmp_path / "out" / "README.md").is_file()
    _run([exe, "inspect", str(next((tmp_path / "assets").rglob("*.glb")))], tmp_path, env)
