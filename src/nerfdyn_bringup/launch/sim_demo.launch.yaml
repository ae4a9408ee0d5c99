# The whole loop in simulation: sim_node -> mask_node -> model_node -> planner_node -> /pusher/cmd_pose.
#   ros2 launch nerfdyn_bringup sim_demo.launch.yaml                        (full ROS 2 Jazzy install)
#   ros2_ws/install/nerfdyn_bringup/lib/nerfdyn_bringup/launch nerfdyn_bringup sim_demo.launch.yaml
#                                                                           (pip environment, after source env.sh)
# Arguments are name:=value, e.g. image_width:=128 image_height:=128 task:=/path/to/task.yaml.
launch:
  - arg: {name: task, default: $(find-pkg-share nerfdyn_planner)/config/tasks/two_box_sorting.yaml,
          description: planning task YAML; sim_node builds its initial scene and planner_node plans it}
  - arg: {name: checkpoint, default: '', description: "model checkpoint.pt ('' = the one nerfdyn_model ships)"}
  - arg: {name: dynamics, default: '', description: "dynamics checkpoint ('' = the full model nerfdyn_model ships; give both or neither)"}
  - arg: {name: image_width, default: '64', description: camera image width in pixels (the model resizes to its own)}
  - arg: {name: image_height, default: '64', description: camera image height in pixels}
  - arg: {name: num_objects, default: '4', description: "boxes in a random scene (unused: the task's scene is built)"}
  - arg: {name: seed, default: '0', description: scene seed}
  - arg: {name: rate_hz, default: '10.0', description: 'camera frame rate in Hz, a float'}
  - arg: {name: use_sim_time, default: 'false', description: use /clock instead of the wall clock (sim_node publishes none)}
  - arg: {name: autostart, default: 'true', description: plan and push as soon as the model is ready}
  - arg: {name: params_file, default: $(find-pkg-share nerfdyn_bringup)/config/sim_demo.yaml,
          description: ROS 2 params file for all four nodes}

  # Each include in its own scoped group, so what it sets stays inside (Jazzy's include is not scoped).
  - group:
      - include:
          file: $(dirname)/sim.launch.yaml
          arg:
            - {name: params_file, value: $(var params_file)}
            - {name: image_width, value: $(var image_width)}
            - {name: image_height, value: $(var image_height)}
            - {name: num_objects, value: $(var num_objects)}
            - {name: seed, value: $(var seed)}
            - {name: rate_hz, value: $(var rate_hz)}
            - {name: use_sim_time, value: $(var use_sim_time)}
            - {name: scene, value: $(var task)}
  - group:
      - include:
          file: $(dirname)/pipeline.launch.yaml
          arg:
            - {name: params_file, value: $(var params_file)}
            - {name: checkpoint, value: $(var checkpoint)}
            - {name: dynamics, value: $(var dynamics)}
            - {name: task, value: $(var task)}
            - {name: autostart, value: $(var autostart)}
            - {name: use_sim_time, value: $(var use_sim_time)}
