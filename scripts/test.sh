#!/usr/bin/env bash
# Run the test suite with ROS discovery kept on this host.
#   scripts/test.sh              # whole suite (test/), then the 30 slowest tests
#   scripts/test.sh --fast       # all but the slow, ray and colcon tests (minutes: your own loop)
#   scripts/test.sh test/envs -x # any pytest arguments (also after --fast)
#   scripts/test.sh --busy [ARGS] # release check: the suite (or ARGS) beside two CPU-bound loops
#                                 # pinned to its own cores (taskset when present); not run in CI
# Creates or reuses $POEM_VENV (default .venv, see scripts/venv.sh) first. pytest's exit status is passed on
# unchanged (5 = no tests collected; .ci/run treats that as a failure).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/venv.sh
py=${POEM_VENV:-$root/.venv}/bin/python
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((30 + $$ % 60))}
busy=0
if [[ ${1:-} == --busy ]]; then
    busy=1
    shift
fi
if [[ ${1:-} == --fast ]]; then
    shift
    set -- -m 'not slow and not ray and not colcon' --durations=10 "${@:-test}"
elif [[ $# -eq 0 ]]; then
    set -- test --durations=30
fi
if [[ $busy -eq 0 ]]; then
    exec "$py" -m pytest "$@"
fi
# A busy machine (a CI runner, a laptop building something else, a robot's own computer): two
# processes that never sleep, on the cores the tests run on, so a test that leans on wall-clock
# speed fails here rather than on someone else's machine.
loops=()
stop_loops() {
    if [[ ${#loops[@]} -gt 0 ]]; then
        kill "${loops[@]}" 2>/dev/null || true
        wait "${loops[@]}" 2>/dev/null || true
    fi
}
trap stop_loops EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
pin=()
if command -v taskset >/dev/null 2>&1; then
    cpus=$(taskset -pc $$ | sed 's/.*: *//')
    pin=(taskset -c "$cpus")
    echo "test.sh --busy: two busy loops and pytest pinned to cores $cpus"
else
    echo 'test.sh --busy: no taskset; two busy loops beside pytest on any core'
fi
for _ in 1 2; do
    "${pin[@]}" bash -c 'while :; do :; done' &
    loops+=($!)
done
set +e
"${pin[@]}" "$py" -m pytest "$@"
rc=$?
set -e
exit $rc
