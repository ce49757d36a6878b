#!/usr/bin/env bash
# Run the system tests (pytest -m system) N times while a CPU hog keeps every core busy,
# then print how often each test passed.  A test that is not N/N is a bug to fix at its cause.
#   bash scripts/stress-check.sh [N] [extra pytest args, e.g. -k faults]
# Needs the .venv that scripts/test.sh makes (made here if missing).  The hog is Debian's
# stress-ng (installed when root and missing), else one Python busy loop per core.
set -uo pipefail
cd "$(dirname "$0")/.."
runs=${1:-5}
shift || true
if ! [[ "$runs" =~ ^[1-9][0-9]*$ ]]; then
    echo "stress-check: N must be a positive whole number, got '$runs'" >&2
    exit 2
fi
if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' || exit 1
fi
cores=$(nproc)
if ! command -v stress-ng >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    (apt-get install -y -q stress-ng >/dev/null 2>&1 || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q stress-ng >/dev/null 2>&1; }) || true
fi
out=$(mktemp -d /tmp/wavehil-stress.XXXXXX)
hogs=()
stop_hogs() { for pid in "${hogs[@]}"; do kill "$pid" 2>/dev/null; done; wait 2>/dev/null; }
trap stop_hogs EXIT
if command -v stress-ng >/dev/null 2>&1; then
    stress-ng --cpu "$cores" --cpu-load 100 --quiet >/dev/null 2>&1 &
    hogs+=($!)
    hog="stress-ng --cpu $cores"
else
    for _ in $(seq "$cores"); do
        python3 -c 'while True: pass' &
        hogs+=($!)
    done
    hog="$cores Python busy loops"
fi
echo "== stress-check: $runs runs of pytest -m system under $hog (results in $out)"
for i in $(seq "$runs"); do
    t0=$(date +%s)
    .venv/bin/python -m pytest -m system -q -p no:cacheprovider --junitxml="$out/run$i.xml" "$@" \
        >"$out/run$i.log" 2>&1
    echo "run $i: exit $? in $(( $(date +%s) - t0 )) s: $(tail -n 1 "$out/run$i.log")"
done
stop_hogs
trap - EXIT
.venv/bin/python - "$out" "$runs" <<'EOF'
import glob, sys
import xml.etree.ElementTree as ET

out, runs = sys.argv[1], int(sys.argv[2])
passed, seen = {}, {}
for path in sorted(glob.glob(f"{out}/run*.xml")):
    for case in ET.parse(path).getroot().iter("testcase"):
        name = f"{case.get('classname')}::{case.get('name')}"
        seen[name] = seen.get(name, 0) + 1
        bad = any(child.tag in ("failure", "error", "skipped") for child in case)
        passed[name] = passed.get(name, 0) + (0 if bad else 1)
width = max((len(n) for n in seen), default=10)
print(f"{'test':<{width}}  passed")
for name in sorted(seen):
    print(f"{name:<{width}}  {passed[name]}/{runs}")
flaky = [n for n in seen if passed[n] < runs]
print(f"{len(seen) - len(flaky)} of {len(seen)} system tests passed {runs}/{runs}")
sys.exit(1 if flaky or not seen else 0)
EOF
