#!/usr/bin/env bash
# Setup: system packages (when root), CGAL >= 6 headers, a virtual environment with the exact
# versions of requirements.lock, the project installed editable into it (its native extensions
# built with the locked build tools), and the CPU build of torch. Idempotent.
#
#   scripts/setup.sh            .venv from requirements.lock (make setup)
#   scripts/setup.sh --latest   .venv-latest with the newest versions pyproject.toml allows
#                               (make test-latest: shows an upstream drift before the lock moves)
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
mode=locked venv=.venv
if [ "${1:-}" = --latest ]; then mode=latest venv=.venv-latest; fi

if ! command -v c++ >/dev/null || ! command -v cmake >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update >/dev/null && apt-get install -y --no-install-recommends g++ cmake >/dev/null
  else
    echo "setup: a C++17 compiler and cmake are needed: sudo apt-get install g++ cmake" >&2; exit 1
  fi
fi
prefix=$(bash scripts/setup-cgal.sh)
# CMAKE_PREFIX_PATH points the extensions' build at the private CGAL copy (if one was needed)
export CMAKE_PREFIX_PATH="${prefix}${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"

[ -x "$venv/bin/python" ] || "$PYTHON" -m venv "$venv"
pip=("$venv/bin/python" -m pip install -q)
"${pip[@]}" --upgrade pip >/dev/null
torch_pin=$(sed -n 's/^\(torch==[^ ]*\).*/\1/p' requirements.lock)
constraints=()
if [ "$mode" = locked ]; then
  # everything but torch at its locked version, then the project without its build isolation,
  # so the locked scikit-build-core and nanobind build the extensions
  grep -v '^torch==' requirements.lock > "$venv/requirements.notorch.txt"
  "${pip[@]}" -r "$venv/requirements.notorch.txt"
  constraints=(-c "$venv/requirements.notorch.txt")  # torch's own dependencies at their locked versions
  "${pip[@]}" --no-deps --no-build-isolation -e .
else
  # newest allowed versions; a separate build folder, so the locked build is not disturbed
  "${pip[@]}" --upgrade --upgrade-strategy eager --config-settings=build-dir=build/latest -e ".[dev,dask,build]"
fi
# torch (optional extra) for the reader and torch skinning: the locked CPU build in both modes
# (the newest PyPI torch for Linux is a CUDA build of several GB), from $PIP_FIND_LINKS or
# PyTorch's CPU index
if ! "$venv/bin/python" -c "import torch, sys; sys.exit(torch.__version__ != '${torch_pin#torch==}')" 2>/dev/null; then
  "${pip[@]}" "$torch_pin" "${constraints[@]}" 2>/dev/null \
    || "${pip[@]}" "$torch_pin" "${constraints[@]}" --extra-index-url https://download.pytorch.org/whl/cpu \
    || echo "setup: $torch_pin not installed; torch tests will be skipped" >&2
fi
"$venv/bin/python" -c "import cgal_wrap, datagen; print('setup: datagen', datagen.__version__, 'with CGAL', cgal_wrap.CGAL_VERSION)"
