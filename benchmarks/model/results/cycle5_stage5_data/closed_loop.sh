# usage: bash closed_loop.sh OBJECTS TASKS FIRST_SEED NAME  (from the repository root)
# The fifth-cycle autoencoder with s5_4800/dynamics.pt, Table 1's budgets. The runs behind closed_loop/, two at a time:
#   4 10 0 b4_s0  beside  4 10 10 b4_s10;  then 1 20 0 b1 and 2 20 0 b2_s0;  then 2 10 20 b2_s20  beside  2 10 30 b2_s30
# merged with: plan_benchmark --merge runs/xl/cl/{b1,b2_s0,b2_s20,b2_s30,b4_s0,b4_s10} --keep-traces failed --out closed_loop
cd "$(dirname "$0")/../../../.." && source env.sh
R=benchmarks/model/results
ros2_ws/install/nerfdyn_planner/lib/nerfdyn_planner/plan_benchmark --objects $1 --tasks $2 --first-seed $3 --configs full \
  --max-samples 3000 --max-seconds 20.0 --max-replans 8 --max-pushes 80 --max-cycles 400 --pushes-per-box 60 --plans-per-box 6 \
  --threads 1 --quiet --trace --autoencoder $R/ae_cycle5/checkpoint.pt \
  --dynamics-full $R/cycle5_stage5_data/s5_4800/dynamics.pt --dynamics-dense $R/cycle5_dynamics/dynamics_dense.pt \
  --out runs/xl/cl/$4
