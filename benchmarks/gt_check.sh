#!/usr/bin/env bash
# Ground-truth export + sim check for every synthetic category (issue 7's first acceptance
# item): synth (60 frames, sensor depth) -> export --from-ground-truth (one hull per link)
# -> check, once with the capture's true meshes (`--true-meshes`: the asset the check
# must pass) and once with meshes fused from the capture's depth (the meshing path).
# Prints one line per category and mesh source with the replay IoU per link and failures.
#   bash benchmarks/gt_check.sh [WORK_DIR]     (default /tmp/video2sim_gt_check; ~6 min)
#   MESHES="true" CATEGORIES="faucet cupboard" bash benchmarks/gt_check.sh
set -uo pipefail
export MUJOCO_GL=egl
work="${1:-/tmp/video2sim_gt_check}"
mkdir -p "$work"
fails=0
for c in ${CATEGORIES:-fridge door cupboard faucet laptop drawer flatdoor liftchair swivel cabinet}; do
  [ -f "$work/cap_$c/transforms.json" ] || video2sim synth --category "$c" --out "$work/cap_$c" --depth sensor > /dev/null 2>&1
  for src in ${MESHES:-true fused}; do
    flag=$([ "$src" = true ] && echo --true-meshes || true)
    asset="$work/asset_${c}_$src"
    s=$(date +%s.%N)
    if ! video2sim export --from-ground-truth "$work/cap_$c" $flag --out "$asset" --collision hull --force --quiet \
         > "$work/export_${c}_$src.log" 2>&1; then
      echo "$c [$src meshes]: export failed: $(tail -1 "$work/export_${c}_$src.log")"; fails=$((fails + 1)); continue
    fi
    video2sim check "$asset" --capture "$work/cap_$c" > "$work/check_${c}_$src.log" 2>&1
    rc=$?
    [ $rc = 0 ] || fails=$((fails + 1))
    echo "$c [$src meshes]: $([ $rc = 0 ] && echo pass || echo FAIL) $(grep -o 'replay IoU.*s)' "$work/check_${c}_$src.log")" \
         "($(python3 -c "import time; print(round(time.time() - $s, 1))") s)"
    grep '^FAIL' "$work/check_${c}_$src.log" | sed 's/^/    /'
  done
done
echo "$fails failed"
