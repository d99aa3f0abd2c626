#!/usr/bin/env bash
# Fault trials of issue #14 on a shipped study: a run stopped midway (SIGTERM) and resumed, two cache
# entries corrupted (one truncated, one replaced by another task's file), two runs into one folder at
# once. Each must exit 0 and give the rows of one clean run. Usage: bash benchmarks/trial_faults.sh [STUDY] [STOP_AFTER_S]
set -u
S=${1:-gain_sweep}; STOP=${2:-3}
D=$(mktemp -d); cd "$D" || exit 1
python3 -m gustctl run $S --out clean --no-report --jobs 2 > clean.log 2>&1; echo "clean rc=$?"
# 1. stopped midway (SIGTERM, handled as Ctrl-C; a background job of a script ignores SIGINT), then resumed
python3 -m gustctl run $S --out work --no-report --jobs 2 > k1.log 2>&1 &
pid=$!; sleep "$STOP"; kill -TERM $pid; wait $pid; echo "interrupted rc=$?"
ls work/trajectories | wc -l
python3 -m gustctl run $S --out work --no-report --jobs 2 > k2.log 2>&1; echo "resume rc=$?"
# 2. corrupt a cache entry (truncate one, copy another over a third)
f=$(ls work/trajectories/*.json | head -1); g=$(ls work/trajectories/*.json | sed -n 2p); h=$(ls work/trajectories/*.json | sed -n 3p)
head -c 100 "$f" > "$f.x" && mv "$f.x" "$f"; cp "$g" "$h"
python3 -m gustctl run $S --out work --no-report --jobs 2 > k3.log 2>&1; echo "after corruption rc=$?"; grep -ci "warn\|recomput" k3.log
# 3. two runs at once into a fresh folder
python3 -m gustctl run $S --out twin --no-report --jobs 1 > t1.log 2>&1 & a=$!
python3 -m gustctl run $S --out twin --no-report --jobs 1 > t2.log 2>&1 & b=$!
wait $a; ra=$?; wait $b; rb=$?; echo "concurrent rc=$ra,$rb"
python3 - <<'PY'
import csv
def rows(p):
    with open(p) as fh: r=list(csv.DictReader(fh))
    return sorted(tuple(sorted((k,v) for k,v in row.items() if k not in ("wall_s","cached"))) for row in r)
c=rows("clean/results.csv"); w=rows("work/results.csv"); t=rows("twin/results.csv")
print("rows", len(c), "killed+corrupted == clean:", c==w, " concurrent == clean:", c==t)
PY
echo "folder: $D"
