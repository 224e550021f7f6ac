#!/bin/bash
# The critic against the real soft return, Reacher-v5 runs at 20k, seeds 0-2.
cd benchmarks   # from the project root
B=../bench       # the sweeps' folders (bench/ beside benchmarks/)
declare -A RUNS=(
  [real-utd1]=$B/box-defaults/runs/Reacher-v5/sac-real
  [real-utd2]=$B/box-utd/runs/Reacher-v5/sac-real-utd2
  [linear-utd1]=$B/box-defaults/runs/Reacher-v5/sac-rehearse
  [linear-utd2]=$B/box-utd/runs/Reacher-v5/sac-rehearse-utd2
  [stored-utd1]=$B/box-states2/runs/Reacher-v5/sac-rehearse-nearest-stored
  [stored-utd2]=$B/box-states/runs/Reacher-v5/sac-rehearse-utd2-nearest-stored
  [h1-utd2]=$B/box-states/runs/Reacher-v5/sac-rehearse-utd2-h1
  [perfect-utd2]=$B/oracle/Reacher-v5/sac-rehearse-utd2-oracle
  [real-state-compiled-reward-utd2]=$B/ens-safe/Reacher-v5/utd2-real-state-compiled-reward
  [compiled-state-real-reward-utd2]=$B/ens-safe/Reacher-v5/utd2-compiled-state-real-reward
  [ensemble-long-utd2]=$B/ens-safe/Reacher-v5/utd2-random-stop99-long
)
for label in "${!RUNS[@]}"; do
  for s in 0 1 2; do
    out=$B/critic/$label-seed$s.json
    [ -f $out ] && continue
    nice ../.venv/bin/python offpolicy_diagnose.py --run ${RUNS[$label]}/seed$s/run --starts 100 --horizon 1 \
      --critic-starts 60 --critic-steps 300 --seed 0 --out $out > /dev/null 2> $B/critic/$label-seed$s.err || echo "failed $label $s"
  done
done
