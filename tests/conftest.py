"""Shared fixtures: paths to ../shared/realdata and ../shared/oracle (tests skip with a reason
when absent), and small procedural meshes. The machine's cache (``DATAGEN_CACHE``) is a folder
of this test session unless a test sets its own, so no test reads or fills the user's cache."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ["DATAGEN_CACHE"] = _CACHE = tempfile.mkdtemp(prefix="datagen-test-cache-")
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
REALDATA = SHARED / "realdata"
ORACLE = SHARED / "oracle"
CHARACTERS = REALDATA / "characters"
MOTIONS = REALDATA / "motions"


def realdata_file(name: str) -> Path:
    """Path of a real character or motion file; skips the test when ../shared/realdata lacks it."""
    for folder in (CHARACTERS, MOTIONS):
        p = folder / name
        if p.exists():
            return p
    pytest.skip(reason=f"../shared/realdata has no {name} (real-data tests run only beside a shared/ checkout)")


@pytest.fixture
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.skip(reason="../shared/realdata is absent (real-data tests run only beside a shared/ checkout)")
    return REALDATA


@pytest.fixture
def oracle() -> Path:
    if not (ORACLE / "index.json").exists():
        pytest.skip(reason="../shared/oracle is absent (Blender reference tests need it)")
    return ORACLE
