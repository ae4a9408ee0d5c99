# usage: bash runs/c6/lane.sh NAME LR CENTER_WEIGHT -- cycle-5 latents: stage 4 variants from dyn3_full
cd /work/main && source env.sh
TD=ros2_ws/install/nerfdyn_model/lib/nerfdyn_model/train_dynamics
EV=ros2_ws/install/nerfdyn_model/lib/nerfdyn_model/evaluate
A=benchmarks/model/results/ae_cycle5/checkpoint.pt C=runs/latents/train4_cycle5 R=runs/c6
V=$(cat benchmarks/model/results/ship3/val_bags.txt)
D="data/train4 data/train4_more data/train4_big"
name=$1 lr=$2 cw=$3
common="--val-data $V --cache $C --autoencoder $A --batch 128 --push-threshold 0.01 --threads 1 --val-rollout-steps 8"
echo "$(date +%T) start $name"
$TD --data $D $common --out $R/$name --variant full --init runs/c5/dyn3_full/dynamics.pt --rollout-steps 20 --steps 198 \
    --minutes 40 --lr $lr --seed 2 --center-weight $cw; echo "$(date +%T) $name rc=$?"
for s in test4 test4b test4c test8; do
  $EV --data data/$s --out $R/eval_${name}_$s --rollouts-only --max-steps 20 --image-every 1000 --variants full --threads 1 --quiet \
      --checkpoint $A --dynamics-full $R/$name/dynamics.pt; echo "$(date +%T) eval $name $s rc=$?"
done
touch $R/$name.done
