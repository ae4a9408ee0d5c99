# A sixth 20-step stage from the shipped full dynamics: with A from undilated grids (as the search reads it) and, as
# the control, with the shipped rule (grids dilated by one voxel). 4,800 episodes, one thread each, in parallel.
cd /work/main && source env.sh
B=ros2_ws/install; TD=$B/nerfdyn_model/lib/nerfdyn_model/train_dynamics
A=benchmarks/model/results/ae_cycle5/checkpoint.pt C=runs/latents/train4_cycle5 R=benchmarks/model/results/s6_train_dilation
V=$(cat benchmarks/model/results/ship3/val_bags.txt)
D="data/train4 data/train4_more data/train4_big data/train4_xl_a data/train4_xl_b"
INIT=src/nerfdyn_model/models/default/dynamics_full.pt
common="--val-data $V --cache $C --autoencoder $A --batch 128 --push-threshold 0.01 --threads 1 --val-rollout-steps 8 --quiet"
s6="--variant full --init $INIT --rollout-steps 20 --steps 198 --minutes 40 --lr 1.5e-4 --seed 4"
echo "$(date +%T) start"
$TD --data $D $common $s6 --train-dilation 0 --out $R/undilated &
$TD --data $D $common $s6 --out $R/control 
wait
echo "$(date +%T) done"
