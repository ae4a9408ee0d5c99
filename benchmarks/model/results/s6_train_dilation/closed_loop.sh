# usage: bash closed_loop.sh OBJECTS TASKS FIRST_SEED MODEL NAME [plan_benchmark options...]  (from anywhere)
# The full model MODEL (undilated | control, the dynamics.pt in the folder of that name here) with the shipped
# autoencoder, through ship5's closed_loop.sh (Table 1's budgets); the dense A model is not used.
cd "$(dirname "$0")"
bash ../ship5/closed_loop.sh $1 $2 $3 full $5 --dynamics-full benchmarks/model/results/s6_train_dilation/$4/dynamics.pt "${@:6}"
