# after b4_s10: one box (20 tasks), then two boxes seeds 0-19, the same models and budgets
cd /work/main && source env.sh
while ! grep -q "done b4_s10" runs/xl/cl_b.log; do sleep 5; done
for job in "1 20 0 b1" "2 20 0 b2_s0"; do
  set -- $job
  echo "$(date +%T) start $4"
  ros2_ws/install/nerfdyn_planner/lib/nerfdyn_planner/plan_benchmark --objects $1 --tasks $2 --first-seed $3 --configs full \
    --max-samples 3000 --max-seconds 20.0 --max-replans 8 --max-pushes 80 --max-cycles 400 --pushes-per-box 60 --plans-per-box 6 \
    --threads 1 --quiet --trace --autoencoder benchmarks/model/results/ae_cycle5/checkpoint.pt \
    --dynamics-full runs/xl/s5_4800/dynamics.pt --dynamics-dense benchmarks/model/results/cycle5_dynamics/dynamics_dense.pt \
    --out runs/xl/cl/$4 > runs/xl/cl_$4.log 2>&1
  echo "$(date +%T) done $4 rc=$?"
done
