# Stage 5 (one more 20-step rollout stage) from the cycle-5 full dynamics: on the 2,400 episodes (control) and on 4,800.
cd /work/main && source env.sh
B=ros2_ws/install; DG=$B/nerfdyn_sim/lib/nerfdyn_sim/datagen TD=$B/nerfdyn_model/lib/nerfdyn_model/train_dynamics
EV=$B/nerfdyn_model/lib/nerfdyn_model/evaluate
A=benchmarks/model/results/ae_cycle5/checkpoint.pt C=runs/latents/train4_cycle5 R=runs/xl
V=$(cat benchmarks/model/results/ship3/val_bags.txt)
D="data/train4 data/train4_more data/train4_big" X="data/train4_xl_a data/train4_xl_b"
INIT=benchmarks/model/results/cycle5_dynamics/dynamics_full.pt
echo "$(date +%T) datagen"
[ -d data/train4_xl_a ] || $DG --out data/train4_xl_a --objects 4 --episodes 1200 --first-episode 2400 --seed 0 --workers 2 --quiet
[ -d data/train4_xl_b ] || $DG --out data/train4_xl_b --objects 4 --episodes 1200 --first-episode 3600 --seed 0 --workers 2 --quiet
echo "$(date +%T) cache"
$TD --data data/train4_xl_a --val-data $V --cache $C --autoencoder $A --out $R/cache_a --threads 1 --cache-only --quiet &
$TD --data data/train4_xl_b --val-data $V --cache $C --autoencoder $A --out $R/cache_b --threads 1 --cache-only --quiet
wait
echo "$(date +%T) stage 5"
common="--val-data $V --cache $C --autoencoder $A --batch 128 --push-threshold 0.01 --threads 1 --val-rollout-steps 8 --quiet"
s5="--variant full --init $INIT --rollout-steps 20 --steps 198 --minutes 40 --lr 1.5e-4 --seed 3"
$TD --data $D $common $s5 --out $R/s5_2400 &
$TD --data $D $X $common $s5 --out $R/s5_4800
wait
echo "$(date +%T) evaluate"
for s in test4 test4b test4c test8; do
  for n in s5_2400 s5_4800; do
    $EV --data data/$s --out $R/eval_${n}_$s --rollouts-only --max-steps 20 --image-every 1000 --variants full --threads 1 --quiet \
        --checkpoint $A --dynamics-full $R/$n/dynamics.pt &
  done
  wait
done
echo "$(date +%T) done"
