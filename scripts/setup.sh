#!/usr/bin/env bash
# One-time setup: system packages (when root), CGAL >= 6 headers, .venv with the project
# installed editable with its dev extras, and the CPU build of torch. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
TORCH_VERSION=${TORCH_VERSION:-2.13.0}

if ! command -v c++ >/dev/null || ! command -v cmake >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update >/dev/null && apt-get install -y --no-install-recommends g++ cmake >/dev/null
  else
    echo "setup: a C++17 compiler and cmake are needed: sudo apt-get install g++ cmake" >&2; exit 1
  fi
fi
prefix=$(bash scripts/setup-cgal.sh)

[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
# CMAKE_PREFIX_PATH points the extension's build at the private CGAL copy (if one was needed)
CMAKE_PREFIX_PATH="${prefix}${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" \
  .venv/bin/python -m pip install -q -e ".[dev]"
# torch (optional extra) for the reader and torch skinning: the CPU build, pinned, unless present
.venv/bin/python -c "import torch" 2>/dev/null || .venv/bin/python -m pip install -q "torch==${TORCH_VERSION}" \
  || echo "setup: torch ${TORCH_VERSION} not installed; torch tests will be skipped" >&2
.venv/bin/python -c "import cgal_wrap, datagen; print('setup: datagen', datagen.__version__, 'with CGAL', cgal_wrap.CGAL_VERSION)"
