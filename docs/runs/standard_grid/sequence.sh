#!/usr/bin/env bash
# How the runs of this directory were made: one sequence of grid cells, each trained to its end.
#
#   (setsid docs/runs/standard_grid/sequence.sh A fig4_ant_navigation:equi fig4_humanoid_navigation:plain >/dev/null 2>&1 &)
#
# Each cell is `<experiment>:<variant>`, run for all its seeds by examples/experiments.py with
# resume=auto (a finished run is skipped, a partial one resumes from its last checkpoint).
# GRID_TREE: a checkout pinned at the grid's commit (default: this repository); GRID_ROOT: the
# run store (default /work/runs/grid); GRID_PYTHON: the interpreter (default: GRID_TREE/.venv).
# Logs go to $GRID_ROOT/../grid_logs. One torch thread per run, at the lowest priority: nice 19,
# and the session's scheduling autogroup lowered too (under setsid the sequence has its own
# group, and nice only ranks processes inside a group).
set -u
name=$1
shift
tree=${GRID_TREE:-$(cd "$(dirname "$0")/../../.." && pwd)}
root=${GRID_ROOT:-/work/runs/grid}
python=${GRID_PYTHON:-$tree/.venv/bin/python}
logs=$root/../grid_logs
mkdir -p "$logs"
cd "$tree" || exit 1
echo 19 >/proc/self/autogroup 2>/dev/null || true
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$tree MUJOCO_GL=egl
for cell in "$@"; do
  exp=${cell%%:*}
  variant=${cell##*:}
  echo "$(date -u +%FT%T) start $cell" >>"$logs/$name.log"
  nice -n 19 "$python" examples/experiments.py run "$exp" preset=standard variants="$variant" \
    root="$root" collector.num_threads=1 ppo.update_threads=1 >>"$logs/$name.$variant.$exp.out" 2>&1
  rc=$?
  echo "$(date -u +%FT%T) end $cell rc=$rc" >>"$logs/$name.log"
done
