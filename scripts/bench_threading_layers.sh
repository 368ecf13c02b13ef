#!/usr/bin/env bash
# numba's threading layers (workqueue, omp, tbb) on the DEM's threaded kernels
# (granfem/generator/dem_parallel.py through scripts/bench_dem_step.py: FIRE relaxation steps of
# the 2,000-disk G353 packing tiled 2 x 2, 8,000 disks, 2 threads), paired A B A B by
# /work/shared/tools/pairtime.py, quiet and beside a busy process (one core of a Python loop),
# and the threads per rank under mpiexec -n 2 (2 threads each, as the user's
# NUMBA_NUM_THREADS=2 allows, against granfem's limit of cores // ranks = 1).
# Each process is bounded by `timeout $cap`: a stall shows as exit code 124 at $cap s.
# Writes scripts/results/threading_layers_N8000.{log,jsonl} (issue 25; docs/benchmarks.md);
# CONDITIONS="busy mpi2" runs only those and appends (the log of each part is kept).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
out=scripts/results/threading_layers_N8000
pairs=${PAIRS:-3}
cap=${CAP:-120}
steps=${STEPS:-2000}
conditions=${CONDITIONS:-quiet busy mpi2}
py=.venv/bin/python
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
export OMPI_MCA_btl_vader_single_copy_mechanism=none
bench="scripts/bench_dem_step.py --packing inputs/packing_G353_N2000.h5 --tile 2 --steps $steps --repeat 1 --jsonl $out.jsonl"
run() {  # layer threads
    echo "BENCH_BUSY=\$busy NUMBA_THREADING_LAYER=$1 timeout $cap $py $bench --threads $2"
}
exec > >(tee -a "$out.log") 2>&1
echo "# CONDITIONS=\"$conditions\" PAIRS=$pairs CAP=$cap STEPS=$steps $(date -u)"
note() { echo "# $* $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"; ps -eo pcpu,args --sort=-pcpu | head -6 | cut -c1-110 | sed 's/^/#   /'; }
for layer in workqueue omp tbb; do  # compile / load the cache once per layer
    NUMBA_THREADING_LAYER=$layer $py $bench --threads 2 --steps 100 --jsonl /dev/null > /dev/null
done
for busy in $conditions; do
    [ "$busy" = mpi2 ] && continue
    export busy
    spinner=
    if [ "$busy" = busy ]; then
        timeout 900 python3 -c 'while True: pass' &
        spinner=$!
    fi
    note "$busy: serial (1 thread) against workqueue (2)"
    python3 /work/shared/tools/pairtime.py -n "$pairs" --warmup 0 -- "$(run workqueue 1)" "$(run workqueue 2)"
    note "$busy: workqueue against omp"
    python3 /work/shared/tools/pairtime.py -n "$pairs" --warmup 0 -- "$(run workqueue 2)" "$(run omp 2)"
    note "$busy: workqueue against tbb"
    python3 /work/shared/tools/pairtime.py -n "$pairs" --warmup 0 -- "$(run workqueue 2)" "$(run tbb 2)"
    if [ -n "$spinner" ]; then kill "$spinner"; fi
done
case " $conditions " in *" mpi2 "*) ;; *) exit 0 ;; esac
export busy=mpi2
note "mpiexec -n 2, 2 threads per rank (NUMBA_NUM_THREADS=2, the user's) against the limit (1)"
python3 /work/shared/tools/pairtime.py -n "$pairs" --warmup 0 -- \
    "BENCH_BUSY=mpi2-user2 NUMBA_NUM_THREADS=2 timeout $cap mpiexec -n 2 $py $bench --threads 2" \
    "BENCH_BUSY=mpi2-limit timeout $cap mpiexec -n 2 $py $bench --threads 2"
note "end"
