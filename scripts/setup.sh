#!/usr/bin/env bash
# One command on a fresh machine: create .venv, install GoalSwarm with everything it needs, then
#   scripts/setup.sh demo   -> run `goalswarm demo`
#   scripts/setup.sh test   -> run the whole test suite
set -euo pipefail
cd "$(dirname "$0")/.."
what="${1:-demo}"
export OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 HF_HUB_OFFLINE=1 TRANSFORMERS_OFFLINE=1
PY="${PYTHON:-python3}"
# headless EGL + Mesa (Debian packages) for the raster camera; without them it falls back to the raycast
bash scripts/install_gl.sh || echo "setup.sh: EGL/Mesa not installed; the camera will use the raycast" >&2
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned: 2.13.0 is the local CPU build; an unpinned torch is a multi-GB CUDA download.
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -e '.[test,ray]'
# MAVProxy (interop tests) without its GUI dependencies: it pins opencv-python, which shares the cv2
# package with opencv-python-headless (uninstalling either one deletes cv2), and pulls in vtk.
.venv/bin/python -m pip install -q --no-deps MAVProxy pynmeagps defusedxml pyserial
export PATH="$PWD/.venv/bin:$PATH"   # as an activated venv: its scripts (mavproxy.py, goalswarm) first
case "$what" in
  demo) exec .venv/bin/goalswarm demo ;;
  test)
    # headless Chromium (Debian's) for the ground-station browser test; without it that test skips
    bash scripts/install_browser.sh || echo "setup.sh: chromium not installed; the browser test will be skipped" >&2
    # -rs: every skip with its reason; -n 2: two workers (pytest-xdist), the suite mostly waits on processes
    exec .venv/bin/python -m pytest -q -rs -p no:cacheprovider -n 2 tests ;;
  *) echo "setup.sh: unknown target '$what' (demo or test)" >&2; exit 2 ;;
esac
