# model_node's parameters with their defaults (ROS 2 params-file format):
#   ros2 run nerfdyn_model model_node --ros-args --params-file \
#     $(ros2 pkg prefix nerfdyn_model)/share/nerfdyn_model/config/model_node.yaml
# All are read-only and validated at start-up (a bad value stops the node with exit code 2).
model_node:
  ros__parameters:
    checkpoint_path: ''                    # '' = the shipped autoencoder (models/default/autoencoder.pt)
    calibration_path: ''                   # '' = $ROS_HOME/nerfdyn/calibration.yaml (sim_node writes it)
    object_table_path: ''                  # '' = the packaged table; must be the one mask_node uses
    labels_topic: /{camera}/object_labels  # mask_node's output, {camera} = calibration camera name
    max_rate_hz: 2.0                       # at most this many encodings per second; older observations dropped
    sync_slop_s: 0.01                      # stamp spread allowed within one multi-view observation
    min_pixels: 3                          # label pixels (in some view) an object needs to be encoded
    device: cpu                            # cpu | cuda | cuda:N
    num_threads: 0                         # torch CPU threads, 0 = torch default
    render_enabled: true                   # publish /nerfdyn/render
    render_every: 1                        # render every n-th encoding
    render_camera: virtual                 # 'virtual' or a calibration camera name (K scaled to the render size)
    render_eye: [0.0, -0.33, 0.64]         # virtual camera position, m (62 deg above the table, from -y)
    render_target: [0.0, 0.0, 0.02]        # point it looks at, m
    render_fov_deg: 45.0                   # vertical field of view
    render_width: 128
    render_height: 128
    time_jump_tolerance_s: 1.0   # s; stamps this much older than the newest (or /clock going back): start afresh
    diagnostics_period: 1.0
    warn_period: 5.0
