# usage: bash closed_loop.sh OBJECTS TASKS FIRST_SEED CONFIG NAME [plan_benchmark options...]  (from anywhere)
# The models shipped as the defaults in src/nerfdyn_model/models/default/ (fifth-cycle autoencoder, stage-5 full
# dynamics, cycle-5 dense A), named by their results folders; Table 1's budgets (600 cycles with six boxes).
cd "$(dirname "$0")/../../../.." && source env.sh
R=benchmarks/model/results
cycles=400; [ "$1" -ge 6 ] && cycles=600
ros2_ws/install/nerfdyn_planner/lib/nerfdyn_planner/plan_benchmark --objects $1 --tasks $2 --first-seed $3 --configs $4 \
  --max-samples 3000 --max-seconds 20.0 --max-replans 8 --max-pushes 80 --max-cycles $cycles --pushes-per-box 60 --plans-per-box 6 \
  --threads 1 --quiet --trace --autoencoder $R/ae_cycle5/checkpoint.pt \
  --dynamics-full $R/cycle5_stage5_data/s5_4800/dynamics.pt --dynamics-dense $R/cycle5_dynamics/dynamics_dense.pt \
  --out runs/ship5/cl/$5 "${@:6}"
