#!/usr/bin/env bash
# Run granfem on two ranks: `bash scripts/run.sh [SCENE.toml] [options]` (default scene:
# inputs/default.toml). Installs what is missing first (scripts/install.sh).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/install.sh"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
export OMPI_MCA_btl_vader_single_copy_mechanism=none
exec mpiexec -n "${GRANFEM_RANKS:-2}" "$here/.venv/bin/python" -m granfem "$@"
