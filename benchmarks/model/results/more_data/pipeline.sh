#!/bin/bash
# The shipped full dynamics: the fourth-cycle autoencoder's latents of 2,400 four-object episodes, stage 1 (1,500
# one-step steps), a rollout stage (396 steps of 10-step rollouts, 3e-4) and a second one (396 more, 1.5e-4),
# then the open-loop evaluations and the contact distance. From the repository root; one thread per process.
set -e
source env.sh
A=benchmarks/model/results/ae_cycle4/checkpoint.pt C=runs/latents/train4_cycle4 R=runs/big
V=$(cat benchmarks/model/results/ship3/val_bags.txt)   # 30 validation episodes, never trained on
D="data/train4 data/train4_more data/train4_big"
[ -d data/train4_big ] || ros2 run nerfdyn_sim datagen --out data/train4_big --objects 4 --episodes 1200 \
    --first-episode 1200 --seed 0 --workers 1        # data/train4 and data/train4_more: the models README
# the latent cache fills on the first run (35 minutes for 1,200 episodes on one core)
ros2 run nerfdyn_model train_dynamics --data $D --val-data $V --cache $C --autoencoder $A --out $R/dyn1_full \
    --variant full --steps 1500 --minutes 20 --batch 128 --push-threshold 0.01 --threads 1 --seed 0 --val-rollout-steps 8
ros2 run nerfdyn_model train_dynamics --data $D --val-data $V --cache $C --autoencoder $A --out $R/dyn2_full \
    --variant full --init $R/dyn1_full/dynamics.pt --rollout-steps 10 --steps 396 --minutes 40 --batch 128 \
    --push-threshold 0.01 --threads 1 --lr 3e-4 --seed 0 --val-rollout-steps 8
ros2 run nerfdyn_model train_dynamics --data $D --val-data $V --cache $C --autoencoder $A --out $R/dyn3_full \
    --variant full --init $R/dyn2_full/dynamics.pt --rollout-steps 10 --steps 396 --minutes 40 --batch 128 \
    --push-threshold 0.01 --threads 1 --lr 1.5e-4 --seed 1 --val-rollout-steps 8
for s in test4 test4b test8 test2; do
  ros2 run nerfdyn_model evaluate --data data/$s --out $R/dyn3_eval_$s --rollouts-only --max-steps 20 --image-every 1000 \
      --variants full --threads 1 --checkpoint $A --dynamics-full $R/dyn3_full/dynamics.pt
done
ros2 run nerfdyn_model evaluate --data data/test2 data/test4 data/test8 --out $R/eval_ship5 --rollouts-only --max-steps 30 \
    --image-every 5 --threads 1 --checkpoint $A --dynamics-full $R/dyn3_full/dynamics.pt \
    --dynamics-dense src/nerfdyn_model/models/default/dynamics_dense.pt
python benchmarks/planner/template_distance.py --autoencoder $A --dynamics $R/dyn3_full/dynamics.pt \
    --out $R/dyn3_template_distance.json
