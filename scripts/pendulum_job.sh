#!/usr/bin/env bash
# The main job on the built-in pendulum: generate the thesis's 7500-sample grid bag, fit POEM,
# judge the deployed actor.pt2 on the true pendulum, plot it. Creates or reuses .venv first.
#   bash scripts/pendulum_job.sh [OUT_DIR] [SEED]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/venv.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((30 + $$ % 60))}
poem=${POEM_VENV:-$root/.venv}/bin/poem
out=${1:-runs/pendulum}
seed=${2:-0}
cfg=config/pendulum.yaml
mkdir -p "$out"
bag=$out/grid-50x50x3
if [[ -d $bag ]]; then
    echo "job: reusing bag $bag"
else
    "$poem" generate pendulum --config "$cfg" --grid 50x50x3 --seed "$seed" --out "$bag"
fi
run=$out/run-seed$seed-$(date +%Y%m%d-%H%M%S)
"$poem" fit "$bag" --config "$cfg" --out "$run" --seed "$seed"
"$poem" evaluate "$run" --config "$cfg" --plot --json > "$run/evaluation.json"
python3 - "$run" <<'PY'
import json, sys
run = sys.argv[1]
ev = json.load(open(f'{run}/evaluation.json'))
print(f"job: return from hanging down over 500 steps: {ev['hanging_down_500']:.1f} "
      f"(gymnasium mean over 20 episodes of 200 steps: {ev['gym_mean_200']:.1f})")
print(f"job: run directory {run} (actor.pt2 deploys with the policy server); plot {ev['plot']}")
PY
