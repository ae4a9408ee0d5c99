# The real cell: four camera drivers (e.g. realsense2_camera, started separately) instead of sim_node;
# mask_node, model_node and planner_node remapped onto the drivers' topics.
#   ros2 launch nerfdyn_bringup real_cell.launch.yaml calibration:=/path/to/cell_calibration.yaml
# The calibration names the cameras cam0..cam3 with the sim's topic names (/camN/image_raw,
# /camN/camera_info); the remaps move them to <camN_ns>/color/image_raw and <camN_ns>/color/camera_info.
# (realsense2_camera 4.x publishes /<camera_namespace>/<camera_name>/color/...: pass camN_ns:=/camera1/camera1.)
# planner_node does not push until told to: autostart defaults to false here.
launch:
  - arg: {name: calibration, description: calibration YAML of the real cell (required; see the README)}
  - arg: {name: cam0_ns, default: /camera1, description: topic prefix of the driver that is calibration camera cam0}
  - arg: {name: cam1_ns, default: /camera2, description: topic prefix of the driver that is calibration camera cam1}
  - arg: {name: cam2_ns, default: /camera3, description: topic prefix of the driver that is calibration camera cam2}
  - arg: {name: cam3_ns, default: /camera4, description: topic prefix of the driver that is calibration camera cam3}
  - arg: {name: checkpoint, default: '', description: "model checkpoint.pt ('' = the one nerfdyn_model ships)"}
  - arg: {name: dynamics, default: '', description: "dynamics checkpoint ('' = the full model nerfdyn_model ships; give both or neither)"}
  - arg: {name: task, default: '', description: "planning task YAML ('' = the planner's default task)"}
  - arg: {name: autostart, default: 'false', description: plan and send pusher commands as soon as the model is ready}
  - arg: {name: use_sim_time, default: 'false', description: use /clock instead of the wall clock}
  - arg: {name: params_file, default: $(find-pkg-share nerfdyn_bringup)/config/real_cell.yaml,
          description: 'ROS 2 params file for mask_node, model_node and planner_node'}
  - arg: {name: fastdds_profile, default: $(find-pkg-share nerfdyn_perception)/config/fastdds_large_images.xml,
          description: 'Fast DDS profile for our nodes (640x480 images need a larger shared-memory segment)'}

  - set_env: {name: FASTRTPS_DEFAULT_PROFILES_FILE, value: $(var fastdds_profile)}

  - group:
      - include:
          file: $(dirname)/pipeline.launch.yaml
          arg:
            - {name: params_file, value: $(var params_file)}
            - {name: calibration, value: $(var calibration)}
            - {name: checkpoint, value: $(var checkpoint)}
            - {name: dynamics, value: $(var dynamics)}
            - {name: task, value: $(var task)}
            - {name: autostart, value: $(var autostart)}
            - {name: use_sim_time, value: $(var use_sim_time)}
            - {name: cam0_image, value: $(var cam0_ns)/color/image_raw}
            - {name: cam1_image, value: $(var cam1_ns)/color/image_raw}
            - {name: cam2_image, value: $(var cam2_ns)/color/image_raw}
            - {name: cam3_image, value: $(var cam3_ns)/color/image_raw}
            - {name: cam0_info, value: $(var cam0_ns)/color/camera_info}
            - {name: cam1_info, value: $(var cam1_ns)/color/camera_info}
            - {name: cam2_info, value: $(var cam2_ns)/color/camera_info}
            - {name: cam3_info, value: $(var cam3_ns)/color/camera_info}
