# mask_node parameters (defaults): mask_node --ros-args --params-file <this file>
mask_node:
  ros__parameters:
    calibration_path: ''                     # '' = $ROS_HOME/nerfdyn/calibration.yaml (what sim_node writes)
    object_table_path: ''                    # '' = the packaged table matching the sim palette
    labels_topic: /{camera}/object_labels    # {camera} = calibration camera name
    morphology_kernel: 0                     # median filter side (odd, 1 = off); 0 = auto: 3 if short side >= 240 px
    diagnostics_period: 1.0                  # s
    warn_period: 5.0                         # s, one warning per camera and reason at most
    check_camera_info: true
    k_tolerance: 0.001                       # px, per K element
    time_jump_tolerance_s: 1.0               # s; stamps this much older than the newest (or /clock going back) = a jump
