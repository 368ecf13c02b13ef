#!/usr/bin/env bash
# The lint (ruff) and the whole test suite, on one rank and then on two (mpiexec -n 2).
# Installs what is missing first (scripts/install.sh). Extra arguments go to both passes
# (e.g. -m paper).
#
# - The one-rank pass spreads the test files over two processes per core (pytest-xdist; many
#   tests wait on processes of their own: 142 s against 156 s with one per core, quiet 2-core
#   machine), the longest files first (tests/conftest.py; xdist would otherwise hand out
#   first the files with most tests). It leaves the paper --quick check (marked
#   two_rank_pass) to the two-rank pass.
# - The two-rank pass skips the tests marked serial (tests/conftest.py; files that are serial
#   throughout are not even collected). It runs after the one-rank pass, not beside it: two
#   ranks that share the cores with other processes wait for each other at every message
#   (one 2,000-disk test of tests/test_extremes.py: 405 s beside four busy loops, against
#   seconds alone). Its ranks yield the core while they wait (mpi_yield_when_idle).
# - The timeout of the two-rank pass only guards against a hang (the 2-rank hang tests have
#   timeouts of their own): it took 18.5 min on a machine busy with other work (load 9-12).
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
    --no-loadscope-reorder --basetemp=/tmp/granfem-pytest-serial \
    -m "not paper and not two_rank_pass" "$@"

echo "== pytest, 2 ranks (mpiexec -n 2; rank 1's output shown only if it fails)"
log=$(mktemp /tmp/granfem-pytest-rank1.XXXXXX)
status=0
OMPI_MCA_mpi_yield_when_idle=1 timeout 3600 mpiexec -n 2 bash -c '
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
