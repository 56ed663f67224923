#!/usr/bin/env bash
# Run the test suite with ROS discovery kept on this host.
#   scripts/test.sh              # whole suite (test/)
#   scripts/test.sh test/envs -x # any pytest arguments
# Creates or reuses $POEM_VENV (default .venv, see scripts/venv.sh) first. pytest's exit status is passed on
# unchanged (5 = no tests collected; .ci/run treats that as a failure).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/venv.sh
py=${POEM_VENV:-$root/.venv}/bin/python
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((30 + $$ % 60))}
if [[ $# -eq 0 ]]; then
    set -- test
fi
exec "$py" -m pytest "$@"
