#!/bin/bash
# usage: batch.sh LABEL 'TRACKER_JSON' [lags] [seeds]: the five windows x lags x seeds on 2 processes, and a summary.
# Environment: NOISE='{...}' (autopilot error overrides), PATCHES=N (keyframe patches, default 28), EXTRA='k=v ...' (more replay.py arguments).
# The appearance file must exist first: replay.py t0=78 t1=90 app_file=/tmp/latitude-replay/app_78.npy makes it.
label=$1; over=$2; lags=${3:-"7 14"}; seeds=${4:-"0 1"}
out=/tmp/latitude-replay/b_$label; mkdir -p $out; rm -f $out/*.json
jobs=()
for w in "38 50" "78 90" "98 108" "124 140" "144 158"; do for l in $lags; do for s in $seeds; do jobs+=("$w $l $s"); done; done; done
run() { set -- $1; cd "$ROOT" && .venv/bin/python docs/results/demo-flight/replay/replay.py t0=$1 t1=$2 lag=$3 seed=$4 tracker="$OVER" noise="$NOISE" patches="$PATCHES" $EXTRA 2>&1 | tail -1 > $OUT/$1_$3_$4.json; }
NOISE=${NOISE:-"{}"}; PATCHES=${PATCHES:-28}; export -f run; export NOISE PATCHES EXTRA OVER="$over" OUT=$out ROOT="$(cd "$(dirname "$0")/../../../.." && pwd)"
printf '%s\n' "${jobs[@]}" | xargs -P 2 -I{} bash -c 'run "{}"'
python3 - "$out" "$label" <<'PY'
import json, glob, sys
rows = [json.loads(open(f).read()) for f in sorted(glob.glob(sys.argv[1] + "/*.json"))]
tot_f = sum(r["fails"] for r in rows); gaps = sum(len(r["gaps3"]) for r in rows); fr = sum(r["frames"] for r in rows)
em = sum(r["err_mean"] * r["frames"] for r in rows) / fr
print(f"{sys.argv[2]}: runs {len(rows)} frames {fr} fails {tot_f} gaps3 {gaps} err_mean {em:.3f} worst max {max(r['err_max'] for r in rows):.2f}")
for r in rows: print("   ", r["window"], "lag", r["lag"], "seed", r["seed"], "fails", r["fails"], "gaps", r["gaps3"], "mean", r["err_mean"], "max", r["err_max"], r["events"])
PY
