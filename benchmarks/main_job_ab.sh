#!/bin/bash
# The main job (sweep + report --worst 5 --holdout 400) before and after, as measured for
# benchmarks/results/main_job_tf10.md.  BASE: a checkout of the old commit (git archive);
# S: the study (default: studies/default.toml with tf = 10 s); W: a scratch directory.
set -u
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BASE=${BASE:?a checkout of the commit to compare with}
W=${W:-/tmp/jaxguide_main_job}
PY=${PY:-$ROOT/.venv/bin/python}
mkdir -p "$W" && rm -rf "$W"/cc "$W"/run*
S=${S:-$W/default_tf10.toml}
[ -f "$S" ] || sed 's/^tf = 100.0/tf = 10.0/' "$ROOT/studies/default.toml" > "$S"
t() { local s=$(date +%s.%N); "$@" > /dev/null 2>&1; local rc=$?; echo "$(echo "$(date +%s.%N) - $s" | bc) rc=$rc"; }
echo "before sweep: $(cd "$BASE" && PYTHONPATH=$BASE t "$PY" -m jaxguide.cli sweep "$S" --out "$W/run0")"
echo "before report: $(cd "$BASE" && PYTHONPATH=$BASE t "$PY" -m jaxguide.cli report "$W/run0" --worst 5 --holdout 400)"
for i in 1 2; do
  echo "after$i sweep: $(cd "$ROOT" && JAXGUIDE_COMPILE_CACHE=$W/cc t "$PY" -m jaxguide.cli sweep "$S" --out "$W/run$i")"
  echo "after$i report: $(cd "$ROOT" && JAXGUIDE_COMPILE_CACHE=$W/cc t "$PY" -m jaxguide.cli report "$W/run$i" --worst 5 --holdout 400)"
done
echo "load $(cat /proc/loadavg)"
