#!/usr/bin/env bash
# The lint (ruff) and the whole test suite, on one rank and on two (mpiexec -n 2), the two
# passes at once. Installs what is missing first (scripts/install.sh). Extra arguments go to
# both passes (e.g. -m paper).
#
# - The two-rank pass skips the tests marked serial (tests/conftest.py: the files that are
#   serial throughout are not even collected) and runs the paper --quick check (marked
#   two_rank_pass), which the one-rank pass leaves to it.
# - The one-rank pass spreads the test files over two processes per core (pytest-xdist; many
#   tests wait on processes of their own), the longest files first (tests/conftest.py; xdist
#   would otherwise hand out first the files with most tests).
# - The ranks yield the core while they wait for each other (OMPI_MCA_mpi_yield_when_idle):
#   a rank waiting for a peer that the other pass keeps off a core gives its core away
#   instead of spinning on it.
# - The one-rank pass's output is shown as it runs; the two-rank pass's (rank 0) when both
#   are done, rank 1's only if it failed.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/install.sh"
cd "$here"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
export OMPI_MCA_btl_vader_single_copy_mechanism=none  # no CMA in containers
py="$here/.venv/bin/python"

echo "== ruff check ."
"$here/.venv/bin/ruff" check .

log0=$(mktemp /tmp/granfem-pytest-rank0.XXXXXX)
log1=$(mktemp /tmp/granfem-pytest-rank1.XXXXXX)
two=""
trap 'if [ -n "$two" ]; then kill "$two" 2>/dev/null || true; fi; rm -f "$log0" "$log1"' EXIT
OMPI_MCA_mpi_yield_when_idle=1 timeout 1200 mpiexec -n 2 bash -c '
    rank=${OMPI_COMM_WORLD_RANK:-0}
    log=$1
    if [ "$rank" != 0 ]; then log=$2; fi
    exec "$0" -m pytest -q -p no:cacheprovider --basetemp=/tmp/granfem-pytest-rank$rank \
        "${@:3}" > "$log" 2>&1' "$py" "$log0" "$log1" "$@" &
two=$!

echo "== pytest, 1 rank ($((2 * $(nproc))) processes, one test file each at a time), and 2 ranks meanwhile"
serial_status=0
"$py" -m pytest -q -p no:cacheprovider -n "$((2 * $(nproc)))" --dist loadfile \
    --no-loadscope-reorder --basetemp=/tmp/granfem-pytest-serial \
    -m "not paper and not two_rank_pass" "$@" || serial_status=$?

status=0
wait "$two" || status=$?
two=""
echo "== pytest, 2 ranks (mpiexec -n 2; rank 1's output shown only if it fails)"
cat "$log0"
if [ "$status" != 0 ]; then
    echo "== rank 1 output"; cat "$log1"
fi
if [ "$serial_status" != 0 ]; then
    echo "== the 1-rank pass failed (status $serial_status; its output above)"
    exit "$serial_status"
fi
exit "$status"
