#!/bin/sh
# The suite on a loaded machine with SIGINT ignored: what a busy CI runner, or a background job
# of a script (which inherits SIGINT ignored), does to it. Not part of every CI run; it must pass.
#
#   tests/stress_check.sh                       # the whole suite (make stress)
#   tests/stress_check.sh tests/test_mcap.py -x # a subset: any pytest arguments
#
# One CPU hog per core (nproc, at normal priority) runs for the whole run; the hogs are stopped
# by their process ids when pytest ends, whatever its result. PY picks the interpreter.
set -eu
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
hogs=""
stop_hogs() {
    for pid in $hogs; do kill "$pid" 2>/dev/null || true; done
}
trap stop_hogs EXIT
for _ in $(seq "$(nproc)"); do
    "$PY" -c "while True: pass" &
    hogs="$hogs $!"
done
echo "stress_check: $(nproc) CPU hogs (pids$hogs), SIGINT ignored" >&2
trap '' INT  # from here on every child inherits SIGINT ignored
"$PY" -m pytest -p no:cacheprovider "$@"
