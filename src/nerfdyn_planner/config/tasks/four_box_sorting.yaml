# nerfdyn box-sorting task with four boxes (the paper's 4-object row): each box to its own bin, about
# 10-14 cm away. Blue and yellow go back (+y) as in two_box_sorting.yaml; green and magenta, in the front
# row, go sideways to the front corners. Every push is straight and no box stands in another's path,
# but the pusher must go round the boxes to get behind each one. Load with nerfdyn_planner.tasks.load_task;
# `make demo ARGS="--task src/nerfdyn_planner/config/tasks/four_box_sorting.yaml"` runs it.
name: four_box_sorting
workspace: {min: [-0.2, -0.2], max: [0.2, 0.2]}
goals:
  blue: {xmin: -0.15, ymin: 0.06, xmax: -0.06, ymax: 0.15}
  yellow: {xmin: 0.06, ymin: 0.06, xmax: 0.15, ymax: 0.15}
  green: {xmin: -0.17, ymin: -0.16, xmax: -0.09, ymax: -0.07}
  magenta: {xmin: 0.09, ymin: -0.16, xmax: 0.17, ymax: -0.07}
initial:
  objects:
    - {name: blue, size: [0.05, 0.04], xy: [-0.09, -0.03], yaw: 0.2}
    - {name: yellow, size: [0.05, 0.05], xy: [0.09, -0.03], yaw: -0.3}
    - {name: green, size: [0.045, 0.04], xy: [-0.03, -0.12], yaw: 0.1}
    - {name: magenta, size: [0.05, 0.04], xy: [0.03, -0.12], yaw: -0.15}
  pusher: {xy: [0.0, 0.03]}
