#!/usr/bin/env bash
# Per-function instruction profile of a firmware image under QEMU (whole run), from the
# icount plugin's per-block counts and the ELF's symbols. Usage:
#   firmware/plugin/profile.sh PLUGIN.so ELF QEMU-COMMAND...   (top 25 functions)
# TOP=N lists N functions. WINDOW=N profiles only the marked regions after the first N marks
# (the image's cop_mark calls; e.g. WINDOW=10 on the M4 images: calibration, the three bench
# regions and model load skipped, so the profile is the agent inits and steps).
set -euo pipefail
plugin=$1 elf=$2
shift 2
NM="$(rustc --print sysroot)/lib/rustlib/$(rustc -vV | awk '/^host:/{print $2}')/bin/llvm-nm"
log=$(mktemp)
args="$plugin,profile=on"
if [ -n "${WINDOW:-}" ]; then
  mark=$("$NM" "$elf" | awk '$3=="cop_mark"{print $1}')
  args="$args,mark=0x$mark,window=$WINDOW"
fi
timeout 300 "$@" -nographic -semihosting-config enable=on,target=native -icount shift=0 \
  -plugin "$args" -d plugin -D "$log" -kernel "$elf" >/dev/null
"$NM" -n --defined-only -C "$elf" >"$log.sym"
python3 - "$log.sym" "$log" <<'PY'
import bisect, collections, sys
syms = []
for line in open(sys.argv[1]):
    parts = line.split(None, 2)
    if len(parts) == 3 and parts[1] in "tTwW":
        syms.append((int(parts[0], 16) & ~1, parts[2].strip()))
syms.sort()
addrs = [a for a, _ in syms]
total, per = 0, collections.Counter()
for line in open(sys.argv[2]):
    f = line.split()
    if len(f) == 3 and f[0] == "icount-tb":
        a, n = int(f[1], 16), int(f[2])
        k = bisect.bisect_right(addrs, a) - 1
        per[syms[k][1] if k >= 0 else "?"] += n
        total += n
for name, n in per.most_common(int(__import__("os").environ.get("TOP", "25"))):
    print(f"{n:12d} {100 * n / total:5.1f}% {name}")
PY
rm -f "$log" "$log.sym"
