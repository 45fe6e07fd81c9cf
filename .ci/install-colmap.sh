#!/usr/bin/env bash
# Installs the real COLMAP clients the database and camera tests compare against:
#   - Debian's `colmap` package (COLMAP 3.8: legacy schema, `feature_extractor`, `mapper`);
#   - a venv at .venv-colmap with pycolmap 4.2.1 (modern schema: rigs, frames) and numpy.
# Idempotent: each step is skipped when its result is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v colmap >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    # xvfb-free: colmap's CLI commands used by the tests need no display.
    apt-get install -y -qq --no-install-recommends colmap >/dev/null
fi

VENV=.venv-colmap
PYCOLMAP_VERSION=4.2.1
if ! "$VENV/bin/python" -c "import pycolmap, numpy, sys; sys.exit(pycolmap.__version__ != '$PYCOLMAP_VERSION')" >/dev/null 2>&1; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install -q --disable-pip-version-check "pycolmap==$PYCOLMAP_VERSION" numpy
fi

echo "colmap: $(command -v colmap)"
echo "pycolmap: $("$VENV/bin/python" -c 'import pycolmap; print(pycolmap.__version__)')"
