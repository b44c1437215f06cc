#!/usr/bin/env bash
# Known-answer test of the instruction counter (insn_count.c): runs
# insn_count_probe under QEMU with the plugin and checks each module's count
# against the probe's loops. Registered by tools/aarch64/CMakeLists.txt when
# the cross build is given the plugin (aarch64.sh does).
#   insn_count_test.sh QEMU PLUGIN SYSROOT PROBE OUTDIR
set -euo pipefail
QEMU="$1" PLUGIN="$2" SYSROOT="$3" PROBE="$4" OUT="$5"
mkdir -p "$OUT"
rm -f "$OUT/insn_probe.json"
"$QEMU" -plugin "$PLUGIN,out=$OUT/insn_probe.json" -L "$SYSROOT" "$PROBE"
python3 - "$OUT/insn_probe.json" <<'PY'
import json, sys
c = json.load(open(sys.argv[1]))
by = {m["name"]: m for m in c["modules"]}
# The loops, and at most this many instructions of marking per step: the
# wrapper after the enter svc and before the leave svc.
expect = {"probe_a": 2 * 1000000, "probe_b": 2 * 3000000}
steps = 4
slack_per_step = 200
ok = True
for name, n in expect.items():
    m = by.get(name)
    if m is None:
        print(f"FAIL {name}: not declared ({c})"); ok = False; continue
    got = m["instructions"]
    good = n <= got <= n + steps * slack_per_step and m["steps"] == steps
    print(f"{'ok  ' if good else 'FAIL'} {name}: {got} instructions in {m['steps']} steps (loops {n})")
    ok = ok and good
if c["bad_marks"] or c["lost"]:
    print(f"FAIL bad_marks {c['bad_marks']} lost {c['lost']}"); ok = False
if not c["outside_steps"] > 0:
    print("FAIL nothing counted outside the steps"); ok = False
sys.exit(0 if ok else 1)
PY
