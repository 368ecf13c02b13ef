#!/usr/bin/env bash
# The lint (ruff) and the whole test suite, on one rank and then on two (mpiexec -n 2).
# Installs what is missing first (scripts/install.sh). Extra arguments go to pytest
# (e.g. -m paper). The one-rank pass spreads the test files over two processes per core
# (pytest-xdist; many tests wait on processes of their own: 142 s against 156 s with one
# per core, quiet 2-core machine); the two-rank pass skips the tests marked serial
# (tests/conftest.py).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/install.sh"
cd "$here"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
export OMPI_MCA_btl_vader_single_copy_mechanism=none  # no CMA in containers
py="$here/.venv/bin/python"

echo "== ruff check ."
"$here/.venv/bin/ruff" check .

echo "== pytest, 1 rank ($((2 * $(nproc))) processes, one test file each at a time)"
"$py" -m pytest -q -p no:cacheprovider -n "$((2 * $(nproc)))" --dist loadfile \
    --basetemp=/tmp/granfem-pytest-serial "$@"

echo "== pytest, 2 ranks (mpiexec -n 2; rank 1's output shown only if it fails)"
log=$(mktemp /tmp/granfem-pytest-rank1.XXXXXX)
status=0
timeout 1200 mpiexec -n 2 bash -c '
    rank=${OMPI_COMM_WORLD_RANK:-0}
    if [ "$rank" = 0 ]; then
        exec "$0" -m pytest -q -p no:cacheprovider --basetemp=/tmp/granfem-pytest-rank0 "${@:2}"
    else
        exec "$0" -m pytest -q -p no:cacheprovider --basetemp=/tmp/granfem-pytest-rank1 "${@:2}" > "$1" 2>&1
    fi' "$py" "$log" "$@" || status=$?
if [ "$status" != 0 ]; then
    echo "== rank 1 output"; cat "$log"
fi
rm -f "$log"
exit "$status"
