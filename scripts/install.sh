#!/usr/bin/env bash
# Create .venv and install the project. Usage: scripts/install.sh [EXTRAS], e.g. "dev" or "dev,server".
# torch==2.13.0 first: it is a CPU build available locally; the project's torch range then installs nothing more.
# The light client (./client, distribution aceslam-client) next: the SDK and the server depend on it,
# and installed from here pip never looks for it on a registry.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "torch==2.13.0"
.venv/bin/python -m pip install -q -e ./client
if [ $# -ge 1 ] && [ -n "$1" ]; then
  .venv/bin/python -m pip install -q -e ".[$1]"
else
  .venv/bin/python -m pip install -q -e .
fi
# dev: nerfstudio's own dataparser, so tests read our nerfstudio export back with it. Only the
# modules that parser imports, --no-deps and outside site-packages (tests put it on PYTHONPATH of
# a subprocess): nerfstudio's full tree (gsplat, nerfacc, open3d, its own torch pins) is gigabytes.
case ",${1:-}," in
  *,dev,*)
    .venv/bin/python -m pip install -q --no-deps --target .venv/nerfstudio-parser --upgrade \
      nerfstudio==1.1.5 jaxtyping==0.3.11 viser==1.1.1 msgspec==0.23.0 zstandard==0.26.0 \
      tensorboard==2.22.0 absl-py==2.5.1
    ;;
esac
