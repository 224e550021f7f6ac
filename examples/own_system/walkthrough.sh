#!/usr/bin/env bash
# docs/own-system.md, command by command: a rig of your own from its logs to a deployed
# policy. Run from the repository's root (so that `examples.own_system` imports):
#
#   bash examples/own_system/walkthrough.sh            # into rig/
#   RIG_DIR=/tmp/rig RIG_BUDGET=512 bash examples/own_system/walkthrough.sh
#
# RIG_BUDGET is the real steps training may spend (default 2048: a few minutes on 2
# cores); the real phases are half of it each, the simulated ones twice as long.
set -euo pipefail

RIG_DIR="${RIG_DIR:-rig}"
BUDGET="${RIG_BUDGET:-2048}"
ENV=examples.own_system.rig_env:RigEnv
step() { printf '\n== %s\n' "$*" >&2; }

step "1. The rig's logs: one row per control tick (and a final one per run), the bench's names"
python -m examples.own_system.make_logs "$RIG_DIR/logs.csv" --runs 20 --seed 0

step "2. Ingest them: map the columns onto the store's fields; the env gives the spaces"
rehearsal ingest "$RIG_DIR/logs.csv" --dataset "$RIG_DIR/data" --env "$ENV" \
    --map run=episode_id --map tick=step --map pos,vel=obs --map cmd=action \
    --done-means auto --max-episode-steps 200 --next-obs next-row-final
rehearsal datasets show "$RIG_DIR/data"

step "3. Compile the simulator and look at its coverage"
rehearsal compile-sim "$RIG_DIR/data" --out "$RIG_DIR/sim" --cells 64 --seed 0
rehearsal inspect "$RIG_DIR/sim"

step "4. Train on the rig, rehearsing in the simulator between real phases"
rehearsal train --sim "$RIG_DIR/sim" --env "$ENV" --real-budget "$BUDGET" \
    --schedule "real:$((BUDGET / 2)),sim:$((BUDGET * 2))" --eval-episodes 3 \
    --seed 0 --out "$RIG_DIR/run"

step "5. Run the trained policy on the rig; record what it does"
rehearsal run "$RIG_DIR/run" --env "$ENV" --episodes 5 --record "$RIG_DIR/data"
rehearsal datasets show "$RIG_DIR/data"
