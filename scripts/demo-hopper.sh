#!/usr/bin/env bash
# The second walkthrough (`make demo-hopper`): start from the shipped Hopper-v5 dataset,
# collect a little more real data, compile a simulator, look at its coverage, train with
# rehearsals for a short real budget, and say what happened. 2 minutes on 2 cores after
# set-up. It shows the loop on a MuJoCo robot, not a result (`make demo` shows one).
#
#   DEMO_DIR=demo-hopper DEMO_BUDGET=12288 bash scripts/demo-hopper.sh
#
# Everything it makes is under $DEMO_DIR (default demo-hopper/); the shipped dataset is copied,
# never written to. A previous demo folder is moved aside to $DEMO_DIR.prev.
set -euo pipefail
cd "$(dirname "$0")/.."

DEMO_DIR="${DEMO_DIR:-demo-hopper}"
BUDGET="${DEMO_BUDGET:-12288}"
SEED="${DEMO_SEED:-0}"
SHIPPED=datasets/hopper-v5-medium

source scripts/demo-common.sh
demo_prepare demo-hopper

step "1/5 Start from the shipped dataset ($SHIPPED: 5000 real transitions of a policy that balances)"
cp -r "$SHIPPED" "$DEMO_DIR/data"
rm -f "$DEMO_DIR/data/_rehearsal/append.lock"

step "2/5 Collect 5000 more real transitions with a random policy (broader coverage)"
rehearsal ingest gym:Hopper-v5 --dataset "$DEMO_DIR/data" --steps 5000 --seed "$SEED"
rehearsal datasets show "$DEMO_DIR/data"

step "3/5 Compile the simulator and look at its coverage"
rehearsal compile-sim "$DEMO_DIR/data" --out "$DEMO_DIR/sim" --cells auto --seed "$SEED"
rehearsal inspect "$DEMO_DIR/sim" --plot "$DEMO_DIR/coverage.png"

step "4/5 Train: PPO, behaviour-cloned on the data, rehearsing between real phases ($BUDGET real steps)"
# --bc-top 0.02: clone the best 2% of the episodes by return, which are the 5 shipped
# ones (returns near 1000; the random policy's 217 episodes return at most ~130).
# Rehearsals use the trainer's defaults: 50-step rollouts from the most recent real
# states with the joint lookup, 8192 simulated steps per 2048 real ones (docs/training.md).
rehearsal train --sim "$DEMO_DIR/sim" --env Hopper-v5 --preset zoo-ppo-hopper \
    --bc-init --bc-top 0.02 --real-budget "$BUDGET" --eval-episodes 5 --eval-every 5000 \
    --eval-budget 30000 \
    --seed "$SEED" --out "$DEMO_DIR/run" --json >"$DEMO_DIR/summary.json"

step "5/5 What happened"
python - "$DEMO_DIR" <<'PY'
import csv
import json
import sys
from pathlib import Path

demo = Path(sys.argv[1])
s = json.loads((demo / "summary.json").read_text())
ev = s["eval"]
bc = s.get("bc_init") or {}


def fmt(x, spec=".1f"):
    return "n/a" if x is None else format(x, spec)


print(f"real steps spent      {s['real_steps']:>9,}  (every one recorded in {s['dataset']}, now version {s['dataset_version']})")
print(f"simulated steps       {s['sim_steps']:>9,}  ({s['sim_steps'] / max(s['real_steps'], 1):.1f} per real step)")
print(f"evaluation steps      {s['eval_steps']:>9,}  (real, unrecorded, within --eval-budget, apart from --real-budget)")
if bc:
    print(f"--bc-init             cloned {bc['episodes']} episodes ({bc['transitions']:,} transitions) before the first phase")
rows = list(csv.DictReader(open(s["metrics"])))
evals = [r for r in rows if r.get("eval_return")]
if evals:
    print("evaluations           real steps -> return (forward velocity)")
    for r in evals:
        vel = f" ({float(r['eval_velocity']):.2f})" if r.get("eval_velocity") else ""
        print(f"                      {int(r['real_steps']):>9,} -> {float(r['eval_return']):.1f}{vel}")
print(f"final evaluation      return {fmt(ev.get('mean_return'))} ± {fmt(ev.get('std_return'))} over {ev.get('episodes')} episodes"
      + (f", forward velocity {fmt(ev.get('mean_velocity'), '.2f')}" if ev.get("mean_velocity") is not None else ""))
print(f"simulators compiled   {s['artifacts_compiled']:>9}  (each warm-started from the last; newest {s['artifact_path']})")
print(f"wall time             {s['wall_seconds']:>9.0f} s")
print()
print(f"run folder            {s['run_dir']}  (config, checkpoints, metrics.csv, TensorBoard logs)")
if s.get("learning_curve"):
    print(f"learning curve        {s['learning_curve']}")
print(f"coverage plot         {demo / 'coverage.png'}")
print()
print("Next:")
print(f"  rehearsal datasets show {s['dataset']}               # the real data, version by version")
print(f"  rehearsal inspect {s['artifact_path']} --per-cell cells.csv")
print(f"  rehearsal eval-sim {demo / 'sim'} --holdout {s['dataset']}   # fidelity on the transitions the run added")
print(f"  rehearsal eval-sim {s['artifact_path']} --policy {s['run_dir']} --env Hopper-v5   # does the policy exploit the simulator?")
print(f"  rehearsal train --resume --out {s['run_dir']}            # (finished runs stop at once)")
print(f"  tensorboard --logdir {s['run_dir']}")
PY
