# usage: bash runs/xl/cl2.sh FIRST_SEED NAME -- two boxes, ten tasks, the stage-5 candidate
cd /work/main && source env.sh
echo "$(date +%T) start $2"
ros2_ws/install/nerfdyn_planner/lib/nerfdyn_planner/plan_benchmark --objects 2 --tasks 10 --first-seed $1 --configs full \
  --max-samples 3000 --max-seconds 20.0 --max-replans 8 --max-pushes 80 --max-cycles 400 --pushes-per-box 60 --plans-per-box 6 \
  --threads 1 --quiet --trace --autoencoder benchmarks/model/results/ae_cycle5/checkpoint.pt \
  --dynamics-full runs/xl/s5_4800/dynamics.pt --dynamics-dense benchmarks/model/results/cycle5_dynamics/dynamics_dense.pt \
  --out runs/xl/cl/$2 > runs/xl/cl_$2.log 2>&1
echo "$(date +%T) done $2 rc=$?"
