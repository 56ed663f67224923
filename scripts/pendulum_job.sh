#!/usr/bin/env bash
# The main job on the built-in pendulum, as ROS 2 nodes in separate processes (`poem demo`):
# sim + sweep behaviour log the thesis's 50x50x3 grid over topics into a bag (recorder), the
# learner node fits POEM to it and announces actor.pt2, the policy server swings the pendulum up
# from hanging down in closed loop, and the return is computed from the recorded joint_states.
# Then the same actor.pt2 is judged offline and plotted. Creates or reuses .venv first.
#   bash scripts/pendulum_job.sh [OUT_DIR] [SEED]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
bash scripts/venv.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((30 + $$ % 60))}
poem=${POEM_VENV:-$root/.venv}/bin/poem
out=${1:-runs/pendulum-$(date +%Y%m%d-%H%M%S)}
seed=${2:-0}
"$poem" demo --config config/pendulum.yaml --out "$out" --seed "$seed"
run=$out/runs/run_0000
"$poem" evaluate "$run" --config config/pendulum.yaml --plot --json > "$run/evaluation.json"
python3 - "$out" "$run" <<'PY'
import json, sys
out, run = sys.argv[1], sys.argv[2]
demo, ev = json.load(open(f'{out}/demo.json')), json.load(open(f'{run}/evaluation.json'))
print(f"job: closed-loop return from hanging down over 500 steps, over topics: "
      f"{demo['closed_loop']['hanging_down_500']:.1f} (offline: {ev['hanging_down_500']:.1f}; "
      f"gymnasium mean over 20 episodes of 200 steps: {ev['gym_mean_200']:.1f})")
print(f"job: run directory {run} (actor.onnx, with its contract, and actor.pt2 deploy with the policy server); plot {ev['plot']}; "
      f"bags {out}/bags and {out}/deploy; node logs {out}/logs")
PY
