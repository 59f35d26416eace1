#!/usr/bin/env bash
# Ground-truth export + sim check for every synthetic category (issue 7's first acceptance
# item): synth (60 frames, sensor depth) -> export --from-ground-truth (one hull per link)
# -> check. Prints one line per category with the replay IoU per link and the failures.
#   bash benchmarks/gt_check.sh [WORK_DIR]     (default /tmp/video2sim_gt_check; ~5 min)
set -uo pipefail
export MUJOCO_GL=egl
work="${1:-/tmp/video2sim_gt_check}"
mkdir -p "$work"
for c in ${CATEGORIES:-fridge door cupboard faucet laptop drawer flatdoor liftchair swivel cabinet}; do
  [ -f "$work/cap_$c/transforms.json" ] || video2sim synth --category "$c" --out "$work/cap_$c" --depth sensor > /dev/null 2>&1
  s=$(date +%s.%N)
  if ! video2sim export --from-ground-truth "$work/cap_$c" --out "$work/asset_$c" --collision hull --force --quiet \
       > "$work/export_$c.log" 2>&1; then
    echo "$c: export failed: $(tail -1 "$work/export_$c.log")"; continue
  fi
  video2sim check "$work/asset_$c" --capture "$work/cap_$c" > "$work/check_$c.log" 2>&1
  rc=$?
  echo "$c: $([ $rc = 0 ] && echo pass || echo FAIL) $(grep -o 'replay IoU.*s)' "$work/check_$c.log")" \
       "($(python3 -c "import time; print(round(time.time() - $s, 1))") s)"
  grep '^FAIL' "$work/check_$c.log" | sed 's/^/    /'
done
