#!/bin/bash
# The full dynamics on 3,600 episodes (data/train4_xl added: datagen --out data/train4_xl --objects 4 --episodes 1200
# --first-episode 2400 --seed 0 --workers 1): the latent cache, the shipped three-stage recipe, the evaluations
set -e
source env.sh    # from the repository root; one thread per process
A=benchmarks/model/results/ae_cycle4/checkpoint.pt C=runs/latents/train4_cycle4 R=runs/xl
mkdir -p $R
V=$(cat benchmarks/model/results/ship3/val_bags.txt)
D="data/train4 data/train4_more data/train4_big data/train4_xl"
echo "$(date +%T) cache start" >> $R/log
ros2 run nerfdyn_model train_dynamics --data $D --cache $C --autoencoder $A --out $R/cache --threads 1 --cache-only --quiet > $R/cache.log 2>&1
echo "$(date +%T) stage1 start" >> $R/log
ros2 run nerfdyn_model train_dynamics --data $D --val-data $V --cache $C --autoencoder $A --out $R/dyn1_full \
    --variant full --steps 1500 --minutes 20 --batch 128 --push-threshold 0.01 --threads 1 --seed 0 --val-rollout-steps 8 > $R/dyn1.log 2>&1
echo "$(date +%T) stage2 start" >> $R/log
ros2 run nerfdyn_model train_dynamics --data $D --val-data $V --cache $C --autoencoder $A --out $R/dyn2_full \
    --variant full --init $R/dyn1_full/dynamics.pt --rollout-steps 10 --steps 396 --minutes 40 --batch 128 \
    --push-threshold 0.01 --threads 1 --lr 3e-4 --seed 0 --val-rollout-steps 8 > $R/dyn2.log 2>&1
echo "$(date +%T) stage3 start" >> $R/log
ros2 run nerfdyn_model train_dynamics --data $D --val-data $V --cache $C --autoencoder $A --out $R/dyn3_full \
    --variant full --init $R/dyn2_full/dynamics.pt --rollout-steps 10 --steps 396 --minutes 40 --batch 128 \
    --push-threshold 0.01 --threads 1 --lr 1.5e-4 --seed 1 --val-rollout-steps 8 > $R/dyn3.log 2>&1
for s in test4 test4b test8 test2; do
  echo "$(date +%T) eval $s" >> $R/log
  ros2 run nerfdyn_model evaluate --data data/$s --out $R/dyn3_eval_$s --rollouts-only --max-steps 20 --image-every 1000 \
      --variants full --threads 1 --checkpoint $A --dynamics-full $R/dyn3_full/dynamics.pt > $R/eval_$s.log 2>&1
done
python benchmarks/planner/template_distance.py --autoencoder $A --dynamics $R/dyn3_full/dynamics.pt \
    --out $R/dyn3_td.json
echo "$(date +%T) done" >> $R/log
