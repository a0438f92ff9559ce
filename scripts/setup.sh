#!/usr/bin/env bash
# One set-up for users, developers and CI: system libraries for headless MuJoCo rendering
# (when run as root on Debian/Ubuntu), then a virtual environment at .venv with the package.
#   ISP_TORCH   pip requirement for PyTorch (default torch==2.13.0, the CPU build on this
#               project's machines; use e.g. "torch" for the CUDA build on a GPU box).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  missing=""
  for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing="$missing $pkg"
  done
  if [ -n "$missing" ]; then
    echo "[setup] installing headless rendering libraries:$missing"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv"
  python3 -m venv .venv
fi
echo "[setup] installing PyTorch (${ISP_TORCH:-torch==2.13.0})"
.venv/bin/python -m pip install -q --disable-pip-version-check "${ISP_TORCH:-torch==2.13.0}"
echo "[setup] installing isp and its dependencies"
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[dev]"
# robomimic's own SequenceDataset reads our files in tests/data/test_robomimic_compat.py. Without its
# dependencies: it pins torchvision (for its models only), and the dataset reader needs none of them.
echo "[setup] installing robomimic 0.3.0 (no dependencies) for the compatibility test"
.venv/bin/python -m pip install -q --disable-pip-version-check --no-deps robomimic==0.3.0
echo "[setup] done: .venv/bin/isp --help"
