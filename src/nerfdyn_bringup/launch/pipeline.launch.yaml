# The perception -> model -> planner half of the graph, for any camera source: mask_node, model_node,
# planner_node. sim_demo.launch.yaml feeds it sim_node's topics, real_cell.launch.yaml remaps it onto
# the camera drivers'. Each node subscribes the calibration's topics (/camN/image_raw, /camN/camera_info)
# and the remaps below move them; the defaults remap every topic onto itself.
# String parameters are written "'$(var x)'": launch_ros types values by YAML rules, the quotes keep a
# path (or '') a string.
launch:
  - arg: {name: params_file, default: $(find-pkg-share nerfdyn_bringup)/config/sim_demo.yaml,
          description: 'ROS 2 params file with mask_node, model_node and planner_node entries'}
  - arg: {name: calibration, default: '',
          description: "calibration YAML ('' = $ROS_HOME/nerfdyn/calibration.yaml, the file sim_node writes)"}
  - arg: {name: checkpoint, default: '', description: "model checkpoint.pt ('' = the one nerfdyn_model ships)"}
  - arg: {name: dynamics, default: '', description: "dynamics checkpoint ('' = the full model nerfdyn_model ships; give both or neither)"}
  - arg: {name: task, default: '', description: "planning task YAML ('' = the planner's default task)"}
  - arg: {name: autostart, default: 'true', description: plan and send pusher commands as soon as the model is ready}
  - arg: {name: use_sim_time, default: 'false', description: use /clock instead of the wall clock}
  - arg: {name: cam0_image, default: /cam0/image_raw, description: topic of camera cam0's images}
  - arg: {name: cam1_image, default: /cam1/image_raw, description: topic of camera cam1's images}
  - arg: {name: cam2_image, default: /cam2/image_raw, description: topic of camera cam2's images}
  - arg: {name: cam3_image, default: /cam3/image_raw, description: topic of camera cam3's images}
  - arg: {name: cam0_info, default: /cam0/camera_info, description: topic of camera cam0's camera_info}
  - arg: {name: cam1_info, default: /cam1/camera_info, description: topic of camera cam1's camera_info}
  - arg: {name: cam2_info, default: /cam2/camera_info, description: topic of camera cam2's camera_info}
  - arg: {name: cam3_info, default: /cam3/camera_info, description: topic of camera cam3's camera_info}

  - node:
      pkg: nerfdyn_perception
      exec: mask_node
      name: mask_node
      output: screen
      param:
        - from: $(var params_file)
        - {name: calibration_path, value: "'$(var calibration)'"}
        - {name: use_sim_time, value: $(var use_sim_time)}
      remap: &camera_remaps
        - {from: /cam0/image_raw, to: $(var cam0_image)}
        - {from: /cam1/image_raw, to: $(var cam1_image)}
        - {from: /cam2/image_raw, to: $(var cam2_image)}
        - {from: /cam3/image_raw, to: $(var cam3_image)}
        - {from: /cam0/camera_info, to: $(var cam0_info)}
        - {from: /cam1/camera_info, to: $(var cam1_info)}
        - {from: /cam2/camera_info, to: $(var cam2_info)}
        - {from: /cam3/camera_info, to: $(var cam3_info)}

  - node:
      pkg: nerfdyn_model
      exec: model_node
      name: model_node
      output: screen
      param:
        - from: $(var params_file)
        - {name: checkpoint_path, value: "'$(var checkpoint)'"}
        - {name: calibration_path, value: "'$(var calibration)'"}
        - {name: use_sim_time, value: $(var use_sim_time)}
      remap: *camera_remaps

  - node:
      pkg: nerfdyn_planner
      exec: planner_node
      name: planner_node
      output: screen
      param:
        - from: $(var params_file)
        - {name: task_path, value: "'$(var task)'"}
        - {name: autostart, value: $(var autostart)}
        - {name: checkpoint_path, value: "'$(var checkpoint)'"}
        - {name: dynamics_path, value: "'$(var dynamics)'"}
        - {name: calibration_path, value: "'$(var calibration)'"}
        - {name: use_sim_time, value: $(var use_sim_time)}
      remap: *camera_remaps
