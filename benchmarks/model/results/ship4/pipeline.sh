#!/bin/bash
# Cycle-4 dynamics: latent cache, stage 1 (1,500 one-step steps), stage 2 (396 steps of 10-step rollouts), evals.
set -e
source env.sh   # run from the repository root
A=benchmarks/model/results/ae_cycle4/checkpoint.pt C=runs/latents/train4_cycle4 R=runs/ship4
V=$(cat benchmarks/model/results/ship3/val_bags.txt)
ros2 run nerfdyn_model train_dynamics --data data/train4/episode_00[0-2]* --out $R/cache_a --cache $C --autoencoder $A --cache-only --threads 1 > $R/cache_a.log 2>&1 &
ros2 run nerfdyn_model train_dynamics --data data/train4/episode_00[3-5]* --out $R/cache_b --cache $C --autoencoder $A --cache-only --threads 1 > $R/cache_b.log 2>&1 &
wait
ros2 run nerfdyn_model train_dynamics --data data/train4_more/episode_00[6-8]* --out $R/cache_c --cache $C --autoencoder $A --cache-only --threads 1 > $R/cache_c.log 2>&1 &
ros2 run nerfdyn_model train_dynamics --data data/train4_more/episode_{009,01}* --out $R/cache_d --cache $C --autoencoder $A --cache-only --threads 1 > $R/cache_d.log 2>&1 &
wait
touch $R/cache.done
for v in full dense; do
  ros2 run nerfdyn_model train_dynamics --data data/train4 data/train4_more --val-data $V --cache $C --autoencoder $A --out $R/dyn1_$v \
      --variant $v --steps 1500 --minutes 20 --batch 128 --push-threshold 0.01 --threads 1 --seed 0 > $R/dyn1_$v.log 2>&1 &
done; wait
for v in full dense; do
  ros2 run nerfdyn_model train_dynamics --data data/train4 data/train4_more --val-data $V --cache $C --autoencoder $A --out $R/dyn2_$v \
      --variant $v --init $R/dyn1_$v/dynamics.pt --rollout-steps 10 --steps 396 --minutes 40 --batch 128 \
      --push-threshold 0.01 --threads 1 --lr 3e-4 --seed 0 --val-rollout-steps 8 > $R/dyn2_$v.log 2>&1 &
done; wait
touch $R/dyn.done
python benchmarks/planner/template_distance.py --autoencoder $A --dynamics $R/dyn2_full/dynamics.pt --out $R/template_distance.json > $R/td.log 2>&1 &
ros2 run nerfdyn_model evaluate --data data/test2 data/test4 data/test8 --out $R/eval_dyn --rollouts-only --max-steps 30 --image-every 5 \
    --threads 1 --checkpoint $A --dynamics-full $R/dyn2_full/dynamics.pt --dynamics-dense $R/dyn2_dense/dynamics.pt > $R/eval_dyn.log 2>&1 &
wait
touch $R/pipeline.done
