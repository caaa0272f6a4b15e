#!/bin/bash
# The README's main job (sweep studies/default.toml, then report --worst 5 --holdout 400), before
# and after: each tree runs it twice in a row with its own compilation cache (run 1 cold, run 2
# warm), so both see the same machine.  Prints one line per command (whole-command wall time)
# and the report/sweep ratio per run.
#   BASE=<a checkout of the old commit, e.g. git archive REV | tar -x -C DIR> bash benchmarks/main_job_ab.sh
# S: the study (default studies/default.toml); W: a scratch directory; PY: the interpreter.
set -u
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BASE=${BASE:?a checkout of the commit to compare with}
W=${W:-/tmp/jaxguide_main_job}
PY=${PY:-$ROOT/.venv/bin/python}
S=$(cd "$(dirname "${S:-$ROOT/studies/default.toml}")" && pwd)/$(basename "${S:-default.toml}")
rm -rf "$W" && mkdir -p "$W"
secs() { local s=$(date +%s.%N); "$@" > /dev/null 2>&1; local rc=$?; printf '%.1f' "$(echo "$(date +%s.%N) - $s" | bc)"; [ $rc = 0 ] || printf ' (rc %s)' $rc; }
echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores; study $S"
for tree in before after; do
  dir=$BASE; [ $tree = after ] && dir=$ROOT
  for i in 1 2; do
    run=$W/$tree$i
    sweep=$(cd "$dir" && PYTHONPATH=$dir JAXGUIDE_COMPILE_CACHE=$W/cc_$tree secs "$PY" -m jaxguide.cli sweep "$S" --out "$run")
    report=$(cd "$dir" && PYTHONPATH=$dir JAXGUIDE_COMPILE_CACHE=$W/cc_$tree secs "$PY" -m jaxguide.cli report "$run" --worst 5 --holdout 400)
    echo "$tree run $i (cache $([ $i = 1 ] && echo cold || echo warm)): sweep $sweep s, report $report s, report/sweep $(echo "scale=2; ${report%% *} / ${sweep%% *}" | bc), load $(cut -d' ' -f1 /proc/loadavg)"
  done
done
