#!/usr/bin/env bash
# CPU evidence for several tasks and transfer (docs/RESULTS.md): the two-task room, 4 seeds.
# 1. both tasks in one run; 2. one run per task; 3. task 1 from scratch vs from task 0's options.
set -e -o pipefail
out=${1:-runs/multitask}
room=tests/data/two_task_room.toml
common=(--maps $room --methods ldsc --seeds 4 --episodes 200 --chunk-steps 500 --eval-every 4
        --eval-episodes 5 --no-progress --set ddpg.hidden=[64,64] --set replay_capacity=20000
        --set smdp_capacity=2000 --set follow_plan=true)
python -m experiments.sweep "${common[@]}" --tree tests/data/two_task_room_tree.json --out $out/both
python -m experiments.sweep "${common[@]}" --tree docs/results/two_task_room/task0_tree.json --out $out/task0
python -m experiments.sweep "${common[@]}" --tree docs/results/two_task_room/task1_tree.json --out $out/task1 \
  --init-from $out/task0/two_task_room/ldsc
