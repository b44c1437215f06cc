#!/usr/bin/env bash
# Instructions per mission-second of each module, on aarch64: replays FILE in
# the deterministic scheduler under QEMU with the counting plugin
# (insn_count.c) and prints a markdown table. Called by `aarch64.sh insn`.
#
#   insn.sh SYSROOT BUILD PLUGIN [FILE]
#
# Without FILE it simulates a 20 s smoke mission (seed 3, every sensor at its
# rate) with the host's release build if there is one, or under QEMU.
# The count is machine-independent: it is what the aarch64 code executes,
# whatever the emulation costs in wall time.
set -euo pipefail
SYSROOT="$1"
BUILD="$2"
PLUGIN="$3"
FILE="${4:-}"
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
OUT="$BUILD/insn"
QEMU=qemu-aarch64   # the dynamic build: qemu-aarch64-static cannot load plugins
SHIM="$BUILD/aarch64/librivermap_qemu_socket_shim.so"
GUEST="$BUILD/tools/rivermap/rivermap"
[ -x "$GUEST" ] || { echo "insn: no $GUEST; run: tools/aarch64/aarch64.sh build" >&2; exit 1; }
command -v "$QEMU" >/dev/null || { echo "insn: no $QEMU (package qemu-user)" >&2; exit 1; }
mkdir -p "$OUT"
guest() { "$QEMU" -L "$SYSROOT" -E "LD_PRELOAD=$SHIM" "$@"; }

if [ -z "$FILE" ]; then
  FILE="$OUT/smoke20.mcap"
  if [ ! -f "$FILE" ]; then
    if [ -x "$ROOT/build/release/tools/rivermap/rivermap" ]; then
      "$ROOT/build/release/tools/rivermap/rivermap" sim --mission smoke --seed 3 --duration 20 --out "$FILE" >/dev/null
    else
      guest "$GUEST" sim --mission smoke --seed 3 --duration 20 --out "$FILE" >/dev/null
    fi
  fi
fi

rm -rf "$OUT/run"
start=$(date +%s)
"$QEMU" -plugin "$PLUGIN,out=$OUT/insn_count.json" -L "$SYSROOT" -E "LD_PRELOAD=$SHIM" \
  "$GUEST" run "$FILE" --insn-markers --no-dds --no-products --out "$OUT/run" >"$OUT/run.log" 2>&1 ||
  { tail -n 20 "$OUT/run.log" >&2; exit 1; }
echo "insn: replayed $FILE under QEMU in $(( $(date +%s) - start )) s (emulated wall time; not a figure)" >&2

python3 - "$OUT/insn_count.json" "$OUT/run/summary.json" "$FILE" <<'EOF'
import json, sys
counts = json.load(open(sys.argv[1]))
summary = json.load(open(sys.argv[2]))
mission_s = (summary["mission_end_ns"] - summary["mission_start_ns"]) / 1e9
steps = {m["name"]: m.get("steps") for m in summary.get("modules", [])}
print(f"aarch64 instructions per mission-second, `{sys.argv[3]}` ({mission_s:.3f} s), "
      "deterministic replay under QEMU (`tools/aarch64/aarch64.sh insn`)\n")
print("| module | steps (plugin / replay) | instructions | per mission-second | per step |")
print("| --- | --- | --- | --- | --- |")
modules_total = 0
for m in sorted(counts["modules"], key=lambda m: -m["instructions"]):
    n, s = m["instructions"], m["steps"]
    modules_total += n
    per_step = f"{n / s:,.0f}" if s else "-"
    print(f"| {m['name']} | {s} / {steps.get(m['name'], '?')} | {n:,} | {n / mission_s:,.0f} | {per_step} |")
print(f"| all modules | | {modules_total:,} | {modules_total / mission_s:,.0f} | |")
o = counts["outside_steps"]
print(f"| outside steps (replay, file reading, runtime) | | {o:,} | {o / mission_s:,.0f} | |")
print(f"| whole process | | {counts['total']:,} | {counts['total'] / mission_s:,.0f} | |")
if counts["lost"] or counts["bad_marks"]:
    print(f"\nwarning: {counts['lost']} instructions on untracked threads, {counts['bad_marks']} malformed marks")
EOF
