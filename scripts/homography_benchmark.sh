#!/usr/bin/env bash
# Runs scripts/homography_benchmark.py (RDD against OpenCV SIFT on warps of the
# Strecha images) in scripts/.venv-eval, created from PyPI on first use.
# Usage: scripts/homography_benchmark.sh [--weights FILE] [--quick] [--max-image-size S] ...
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
venv=$here/.venv-eval
# Pinned so that SIFT and RANSAC give the same numbers from run to run.
packages=(opencv-python-headless==5.1.0.95 numpy==2.4.6)
if ! "$venv/bin/python" -c 'import cv2, numpy' 2>/dev/null; then
  echo "homography_benchmark: creating $venv (${packages[*]})" >&2
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet "${packages[@]}"
fi
exec "$venv/bin/python" "$here/homography_benchmark.py" "$@"
