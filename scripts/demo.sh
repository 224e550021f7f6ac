#!/usr/bin/env bash
# The README's main job (`make demo`): what the real data buys with and without rehearsal.
# On Pendulum-v1, collect 2000 real transitions with a random policy, compile a simulator
# from them, then train PPO twice on the same real budget, side by side: real-only, and
# rehearsing in the simulator between real phases. Both curves are printed and plotted.
# About 3 minutes on 2 cores after set-up.
#
#   DEMO_DIR=demo DEMO_BUDGET=20000 DEMO_SEED=0 bash scripts/demo.sh
#
# Everything it makes is under $DEMO_DIR (default demo/). A previous demo folder is moved
# aside to $DEMO_DIR.prev. The Hopper-v5 walkthrough is scripts/demo-hopper.sh.
set -euo pipefail
cd "$(dirname "$0")/.."

DEMO_DIR="${DEMO_DIR:-demo}"
BUDGET="${DEMO_BUDGET:-20000}"
SEED="${DEMO_SEED:-0}"
ENV_ID=Pendulum-v1
EVAL=(--eval-episodes 5 --eval-every 2000 --eval-budget "$BUDGET")

source scripts/demo-common.sh
demo_prepare demo
# Two runs share 2 cores: one torch thread each.
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

step "1/4 Collect 2000 real transitions of $ENV_ID with a random policy"
rehearsal ingest "gym:$ENV_ID" --dataset "$DEMO_DIR/data" --steps 2000 --seed "$SEED"

step "2/4 Compile the simulator from them and look at its coverage"
rehearsal compile-sim "$DEMO_DIR/data" --out "$DEMO_DIR/sim" --cells auto --seed "$SEED"
rehearsal inspect "$DEMO_DIR/sim" --plot "$DEMO_DIR/coverage.png"
# The real-only run records its real steps too: into its own copy of the data.
cp -r "$DEMO_DIR/data" "$DEMO_DIR/data-real-only"

step "3/4 Train PPO on $BUDGET real steps, twice, side by side: real-only and rehearsing"
# Both evaluate 5 episodes on the real env every 2000 real steps, within an evaluation
# budget of their own (counted apart from --real-budget). Both train PPO, on which the
# rehearsal's gain shows here (on Box actions --algo defaults to SAC, which real-only is
# level with rehearsing on Pendulum-v1: docs/benchmarks.md). The rehearsing run uses the
# trainer's defaults for PPO: 2048 real steps, then 8192 simulated ones from the recent
# real states (docs/training.md); after each real phase its simulator is recompiled.
rehearsal train --env "$ENV_ID" --algo ppo --schedule real-only --dataset "$DEMO_DIR/data-real-only" \
    --real-budget "$BUDGET" "${EVAL[@]}" --seed "$SEED" --out "$DEMO_DIR/real-only" \
    --json >"$DEMO_DIR/real-only.json" 2>"$DEMO_DIR/real-only.log" &
real_only=$!
echo "real-only run in the background (its log: $DEMO_DIR/real-only.log); the rehearsing run:" >&2
rehearsal train --sim "$DEMO_DIR/sim" --env "$ENV_ID" --algo ppo --real-budget "$BUDGET" "${EVAL[@]}" \
    --seed "$SEED" --out "$DEMO_DIR/rehearsing" --json >"$DEMO_DIR/rehearsing.json"
if ! wait "$real_only"; then
    echo "demo: the real-only run failed; see $DEMO_DIR/real-only.log" >&2
    exit 1
fi

step "4/4 What the real data bought each"
python - "$DEMO_DIR" <<'PY'
import csv
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

demo = Path(sys.argv[1])
runs = {name: json.loads((demo / f"{name}.json").read_text()) for name in ("real-only", "rehearsing")}


def curve(summary):
    rows = csv.DictReader(open(summary["metrics"]))
    return [(int(r["real_steps"]), float(r["eval_return"])) for r in rows if r.get("eval_return")]


curves = {name: dict(curve(s)) for name, s in runs.items()}
steps = sorted(set(curves["real-only"]) | set(curves["rehearsing"]))
print("real return (mean of 5 episodes) against real training steps")
print(f"{'real steps':>12}  {'real-only':>10}  {'rehearsing':>10}")
for x in steps:
    cells = [f"{curves[n][x]:10.1f}" if x in curves[n] else f"{'':>10}" for n in curves]
    print(f"{x:>12,}  " + "  ".join(cells))
print()
print(f"{'':>24}{'real-only':>12}{'rehearsing':>12}")
for label, key in [
    ("real training steps", "real_steps"),
    ("real evaluation steps", "eval_steps"),
    ("simulated steps", "sim_steps"),
    ("wall time (s)", "wall_seconds"),
]:
    print(f"{label:<24}" + "".join(f"{runs[n][key]:>12,.0f}" for n in runs))
final = {n: runs[n]["eval"].get("mean_return") for n in runs}
print(f"{'final real return':<24}" + "".join(f"{final[n]:>12.1f}" for n in runs))

fig, ax = plt.subplots(figsize=(7, 4.2))
for name, colour in (("real-only", "tab:grey"), ("rehearsing", "tab:blue")):
    xs = sorted(curves[name])
    ax.plot(xs, [curves[name][x] for x in xs], marker="o", color=colour, label=name)
ax.set_xlabel("real training steps")
ax.set_ylabel("real return (5 episodes)")
ax.set_title("Pendulum-v1, PPO: the same real steps, with and without rehearsal")
ax.grid(alpha=0.3)
ax.legend()
fig.tight_layout()
fig.savefig(demo / "curves.png", dpi=110)
print()
print(f"curves                  {demo / 'curves.png'}")
print(f"run folders             {runs['real-only']['run_dir']}  {runs['rehearsing']['run_dir']}")
print(f"the real data           {runs['rehearsing']['dataset']} (every real step of the rehearsing run, versioned)")
print()
print("One seed shows the shape, not a result: over 5 seeds the measured returns at 20k are in")
print("docs/benchmarks.md (Pendulum-v1 and InvertedPendulum-v5).")
print()
print("Next:")
print(f"  rehearsal run {runs['rehearsing']['run_dir']} --env Pendulum-v1 --episodes 5   # run the kept policy")
print(f"  rehearsal inspect {runs['rehearsing']['artifact_path']} --map {demo / 'map.png'} --run {runs['rehearsing']['run_dir']}")
print(f"  rehearsal datasets show {runs['rehearsing']['dataset']}")
print("  make demo-hopper     # the same loop on Hopper-v5, from a shipped dataset")
PY
