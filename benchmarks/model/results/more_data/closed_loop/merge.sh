#!/bin/bash
# Table 1 on the models shipped with the 2,400-episode full dynamics: the full and control-tree rows run on it
# (runs/cl7), the dense rows (the dense model and autoencoder are unchanged) from runs/cl5 and runs/cl6.
cd /work/main && source env.sh
S=""
for d in runs/cl7/full_b1_s0 runs/cl7/full_b2_s{0,10,20,30} runs/cl7/full_b4_s{0,5,10,15} runs/cl7/full_b6_s{0,2,4,6,8}; do [ -f $d/plan_benchmark.json ] && S="$S $d"; done
S="$S runs/cl5/dense_b1_s0 runs/cl5/dense_b2_s0 runs/cl5/dense_b2_s20 runs/cl5/dense_b4_s0 runs/cl5/dense_b4_s5 runs/cl5/dense_b4_s10 runs/cl5/dense_b4_s15"
for s in 0 3 5 6 7 8 9; do for d in runs/cl6/dense_b6_s$s runs/cl5/dense_b6_s$s; do [ -f $d/plan_benchmark.json ] && S="$S $d"; done; done
for d in runs/cl7/control_tree_b1_s0 runs/cl7/control_tree_b2_s{0,10,20,30} runs/cl7/control_tree_b4_s{0,5,10,15} runs/cl7/control_tree_b6_s{0,5}; do [ -f $d/plan_benchmark.json ] && S="$S $d"; done
echo $S
ros2 run nerfdyn_planner plan_benchmark --merge $S --keep-traces failed --out runs/table1_5
