#!/bin/bash
# The dynamics on the fifth-cycle autoencoder's latents: the latent cache of 2,400 four-object episodes (two halves
# filled side by side), the full model in four stages (1,500 one-step steps; 396 steps of 10-step rollouts at 3e-4;
# 396 more at 1.5e-4; 198 steps of 20-step rollouts at 1.5e-4) and dense A on 1,200 episodes (stage 1 and one
# rollout stage), then the open-loop evaluations and the contact distance. From the repository root, after
# `source env.sh`; one torch thread per process, two processes at a time on a 2-core machine.
set -e
A=benchmarks/model/results/ae_cycle5/checkpoint.pt C=runs/latents/train4_cycle5 R=runs/c5
V=$(cat benchmarks/model/results/ship3/val_bags.txt)   # 30 validation episodes, never trained on
D="data/train4 data/train4_more data/train4_big"       # datagen commands: src/nerfdyn_model/models/default/README.md
TD="ros2 run nerfdyn_model train_dynamics" EV="ros2 run nerfdyn_model evaluate"
# 1. the cache, two halves at once (28 minutes each on the AVX-512 EPYC)
$TD --data data/train4 data/train4_more --val-data $V --cache $C --autoencoder $A --out $R/cache_a --threads 1 --cache-only &
$TD --data data/train4_big --val-data $V --cache $C --autoencoder $A --out $R/cache_b --threads 1 --cache-only
wait
common="--val-data $V --cache $C --autoencoder $A --batch 128 --push-threshold 0.01 --threads 1 --val-rollout-steps 8"
# 2. full (this lane) and dense A (beside it)
(
$TD --data data/train4 data/train4_more $common --out $R/dyn1_dense --variant dense --steps 1500 --minutes 20 --seed 0
$TD --data data/train4 data/train4_more $common --out $R/dyn2_dense --variant dense --init $R/dyn1_dense/dynamics.pt \
    --rollout-steps 10 --steps 396 --minutes 40 --lr 3e-4 --seed 0
) &
$TD --data $D $common --out $R/dyn1_full --variant full --steps 1500 --minutes 20 --seed 0
$TD --data $D $common --out $R/dyn2_full --variant full --init $R/dyn1_full/dynamics.pt --rollout-steps 10 --steps 396 \
    --minutes 40 --lr 3e-4 --seed 0
$TD --data $D $common --out $R/dyn3_full --variant full --init $R/dyn2_full/dynamics.pt --rollout-steps 10 --steps 396 \
    --minutes 40 --lr 1.5e-4 --seed 1
$TD --data $D $common --out $R/dyn4_full --variant full --init $R/dyn3_full/dynamics.pt --rollout-steps 20 --steps 198 \
    --minutes 40 --lr 1.5e-4 --seed 2
wait
# 3. open loop, 20 steps, on the five test sets; the contact distance on straight pushes
for s in test4 test4b test4c test8 test2; do
  $EV --data data/$s --out $R/eval_dense_$s --rollouts-only --max-steps 20 --image-every 1000 --threads 1 --quiet \
      --checkpoint $A --variants dense_A --dynamics-dense $R/dyn2_dense/dynamics.pt
  $EV --data data/$s --out $R/eval_full4_$s --rollouts-only --max-steps 20 --image-every 1000 --threads 1 --quiet \
      --checkpoint $A --variants full --dynamics-full $R/dyn4_full/dynamics.pt
done
python benchmarks/planner/template_distance.py --autoencoder $A --dynamics $R/dyn4_full/dynamics.pt --out $R/template_distance.json
