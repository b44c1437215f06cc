#!/usr/bin/env bash
# The timing tables of issue 9: `rivermap run FILE --realtime --timing` (every
# module on its thread of the static table, inputs played onto loopback DDS at
# their recorded times) once on an idle machine and once per core with a
# normal-priority busy loop pinned to that core, then one markdown table per
# run: per module its thread, steps, deadline misses, cycle time p50 / p99 /
# max, CPU time per mission-second and memory against budget, and per output
# topic the latency from capture (timestamp_sample) to publish, p50 / p99 /
# max. The last line of each table is the whole process's CPU per
# mission-second (DDS, the player and the recorder included).
#
#   tools/timing.sh [RECORDING.mcap] [OUT_DIR]
#
# RECORDING defaults to the bundled mission (generated and cached on first
# use); OUT_DIR (default ./timing-out) gets a run directory and a timing JSON
# per run. BUILD_DIR (default build/release) holds rivermap (or set RIVERMAP).
# RUNS (default "idle load_core0 load_core1") picks the runs and their order:
# river2km takes 11 min per run.
# Needs python3 (Debian's) for the tables, taskset (util-linux) for the load.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
rec="${1:-}"
out="${2:-./timing-out}"
build="${BUILD_DIR:-$root/build/release}"
rivermap="${RIVERMAP:-$build/tools/rivermap/rivermap}"
[[ -x "$rivermap" ]] || { echo "timing.sh: no binary $rivermap (set BUILD_DIR)" >&2; exit 2; }
[[ -z "$rec" || -f "$rec" ]] || { echo "timing.sh: no recording $rec" >&2; exit 3; }
mkdir -p "$out"

load_pid=""
stop_load() {
  if [[ -n "$load_pid" ]]; then
    kill "$load_pid" 2>/dev/null || true
    wait "$load_pid" 2>/dev/null || true
    load_pid=""
  fi
}
trap stop_load EXIT

run() {  # label [core to load]
  local label="$1" core="${2:-}"
  if [[ -n "$core" ]]; then
    taskset -c "$core" bash -c 'while :; do :; done' &
    load_pid=$!
  fi
  echo "timing.sh: $label -> $out/$label" >&2
  # shellcheck disable=SC2086  # no recording: the bundled mission
  "$rivermap" run $rec --realtime --no-products --out "$out/$label" --timing "$out/$label.json" >"$out/$label.log"
  stop_load
}

runs="${RUNS:-idle load_core0 load_core1}"
for label in $runs; do
  case "$label" in
    idle) run idle ;;
    load_core0) run load_core0 0 ;;
    load_core1) run load_core1 1 ;;
    *) echo "timing.sh: unknown run '$label' (idle, load_core0, load_core1)" >&2; exit 2 ;;
  esac
done

# shellcheck disable=SC2086  # one word per run
python3 - "$out" $runs <<'EOF'
import json, sys
out = sys.argv[1]
def ms(ns): return f"{ns / 1e6:.3f}"
for label in sys.argv[2:]:
    t = json.load(open(f"{out}/{label}.json"))
    print(f"\n**{label}** ({t['mission_s']:.1f} s of mission, {t['process_wall_s']:.1f} s wall)\n")
    print("| module | thread | steps | misses | cycle p50 / p99 / max [ms] | CPU [core-s/s] | memory used / budget | output | latency p50 / p99 / max [ms] |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for m in t["modules"]:
        c = m["cycle_ns"]
        mem = f"{m['memory_used_bytes'] / 2**20:.1f} / {m['memory_budget_bytes'] / 2**20:.1f} MiB"
        outs = [o for o in m["outputs"] if o["count"] > 0] or [None]
        for i, o in enumerate(outs):
            head = (f"| {m['name']} | {m['thread']} | {m['steps']} | {m['deadline_misses']} | "
                    f"{ms(c['p50'])} / {ms(c['p99'])} / {ms(c['max'])} | {m['cpu_per_mission_s']:.4f} | {mem} | "
                    if i == 0 else "| | | | | | | | ")
            if o is None:
                print(head + "- | - |")
            else:
                l = o["latency_ns"]
                print(head + f"{o['topic']} ({o['count']}) | {ms(l['p50'])} / {ms(l['p99'])} / {ms(l['max'])} |")
    print(f"\nmodules {t['modules_cpu_per_mission_s']:.3f}, whole process {t['process_cpu_per_mission_s']:.3f} "
          f"core-s per mission-second; {t['deadline_misses']} deadline misses; peak RSS "
          f"{t['process_peak_rss_bytes'] / 2**20:.0f} MiB")
EOF
