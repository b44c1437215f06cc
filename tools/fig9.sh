#!/usr/bin/env bash
# Paper Fig. 9 on a simulated mission: the state estimator in three variants,
# (a) VO only, (b) VO + IMU, (c) VO + IMU + GPS at 0.2 Hz (configs in
# tools/fig9/variant_{a,b,c}.yaml: stereo_vo + state_estimator only, the
# altimeter on in b and c), graded by `rivermap eval` and tools/fig9's
# fig9_paths, with the top view written as a PNG.
#
#   tools/fig9.sh RECORDING.mcap [OUT_DIR] [PNG]
#
# OUT_DIR (default ./fig9-out) gets a run directory per variant; PNG defaults
# to docs/img/fig9_river2km.png. BUILD_DIR (default build/release) holds the
# rivermap and fig9_paths binaries (or set RIVERMAP and FIG9_PATHS).
# Columns: ate_m / ate_aligned_m / rpe_pct from `rivermap eval --json`
# (RMSE; aligned: rigid Umeyama; RPE per 10 m of true path); path_m = true
# path length over the estimate's span; final_m = last estimate's position
# error, no alignment; drift_pct = that error after aligning the first
# estimated pose onto the truth, / path_m; worst_pct = the largest
# start-aligned error / true distance so far (after 100 m; an out-and-back
# mission's return leg cannot hide the drift there); run_s = wall time of the
# run. OUT_DIR/LABEL_error.csv: the error per estimate.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
rec="${1:?usage: tools/fig9.sh RECORDING.mcap [OUT_DIR] [PNG]}"
out="${2:-./fig9-out}"
png="${3:-$root/docs/img/fig9_river2km.png}"
build="${BUILD_DIR:-$root/build/release}"
rivermap="${RIVERMAP:-$build/tools/rivermap/rivermap}"
fig9_paths="${FIG9_PATHS:-$build/tools/fig9/fig9_paths}"
for b in "$rivermap" "$fig9_paths"; do
  [[ -x "$b" ]] || { echo "fig9.sh: no binary $b (set BUILD_DIR)" >&2; exit 2; }
done
[[ -f "$rec" ]] || { echo "fig9.sh: no recording $rec" >&2; exit 3; }
mkdir -p "$out" "$(dirname "$png")"

declare -A label=([a]="a_vo" [b]="b_vo_imu" [c]="c_vo_imu_gps")
declare -A secs
for v in a b c; do
  dir="$out/${label[$v]}"
  echo "fig9.sh: variant $v -> $dir" >&2
  t0=$(date +%s.%N)
  "$rivermap" run "$rec" --config "$here/fig9/variant_$v.yaml" --out "$dir" --no-dds > "$dir.log" 2>&1 \
    || { echo "fig9.sh: run $v failed (see $dir.log)" >&2; exit 1; }
  t1=$(date +%s.%N)
  secs[$v]=$(echo "$t1 - $t0" | bc)
  "$rivermap" eval "$dir" --json > "$dir.eval.json" 2> "$dir.eval.log" \
    || { echo "fig9.sh: eval $v failed (see $dir.eval.log)" >&2; exit 1; }
done
"$fig9_paths" --truth "$rec" --png "$png" --csv "$out" --title "Fig. 9: $(basename "$rec")" \
  "a=$out/${label[a]}" "b=$out/${label[b]}" "c=$out/${label[c]}" > "$out/paths.txt"

num() { jq -r --arg k "$1" '.[$k] // "n/a"' "$2"; }
fmt() { if [[ "$2" =~ ^-?[0-9.]+([eE][-+]?[0-9]+)?$ ]]; then printf "%.${1}f" "$2"; else printf '%s' "$2"; fi; }
printf '%-14s %7s %9s %14s %8s %8s %8s %10s %10s %7s\n' variant poses ate_m ate_aligned_m rpe_pct path_m final_m drift_pct worst_pct run_s
for v in a b c; do
  j="$out/${label[$v]}.eval.json"
  read -r _ _ path final drift worst < <(awk -v r="$v" '$1 == r' "$out/paths.txt")
  printf '%-14s %7s %9s %14s %8s %8s %8s %10s %10s %7s\n' "${label[$v]}" "$(num pose_count "$j")" \
    "$(fmt 3 "$(num ate_m "$j")")" "$(fmt 3 "$(num ate_aligned_m "$j")")" "$(fmt 3 "$(num rpe_pct "$j")")" \
    "$(fmt 1 "$path")" "$(fmt 2 "$final")" "$(fmt 3 "$drift")" "$(fmt 3 "$worst")" "$(fmt 1 "${secs[$v]}")"
done
echo "plot: $png"
