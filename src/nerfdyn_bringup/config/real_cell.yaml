# Parameters of real_cell.launch.yaml (ROS 2 params-file format), keyed by the launch file's node names.
# calibration_path, checkpoint_path, task_path, autostart and use_sim_time come from the launch
# arguments, passed after this file (the later value wins).
mask_node:
  ros__parameters:
    object_table_path: ''          # tune a table for the cell's lighting with hsv_tool and put its path here
    labels_topic: /{camera}/object_labels
    morphology_kernel: 0           # 0 = auto: 3x3 median at 640x480
    diagnostics_period: 1.0
    warn_period: 5.0
    check_camera_info: true        # the drivers' camera_info must match the calibration
    k_tolerance: 0.001             # px per K element; raise it if the driver rounds K differently

model_node:
  ros__parameters:
    use_sim_time: false
    # checkpoint_path and calibration_path come from the launch arguments; defaults of the rest below
    # (all documented in nerfdyn_model/config/model_node.yaml).
    object_table_path: ''                  # the table mask_node uses (tuned for the cell's lighting)
    labels_topic: /{camera}/object_labels
    max_rate_hz: 2.0                       # encodings per second at most; older observations are dropped
    sync_slop_s: 0.01
    min_pixels: 3
    device: cpu                            # cpu | cuda | cuda:N
    num_threads: 0                         # torch CPU threads, 0 = torch default
    render_enabled: true
    render_every: 1
    render_camera: virtual                 # or a calibration camera name, e.g. cam0
    render_eye: [0.0, -0.33, 0.64]
    render_target: [0.0, 0.0, 0.02]
    render_fov_deg: 45.0
    render_width: 128
    render_height: 128
    diagnostics_period: 1.0
    warn_period: 5.0

planner_node:
  ros__parameters:
    use_sim_time: false
    # task_path and autostart come from the launch arguments; defaults of the rest below (all documented
    # in nerfdyn_planner/config/planner_node.yaml).
    checkpoint_path: ''                    # '' = the shipped autoencoder
    dynamics_path: ''                      # '' = the shipped full dynamics model
    calibration_path: ''                   # '' = $ROS_HOME/nerfdyn/calibration.yaml
    object_table_path: ''                  # '' = the packaged table; must be the one mask_node uses
    labels_topic: /{camera}/object_labels
    pusher_pose_topic: /robot/pusher_pose  # set to the robot bridge's measured pusher pose (PoseStamped, world);
                                           # without one the planner waits ('no pusher pose') and sends nothing
    sync_slop_s: 0.01
    max_samples: 3000                      # LS-RRT budget per plan: tree size
    max_seconds: 30.0                      # and seconds
    rrt_batch: 16
    seed: 0
    steer: 0.9                             # P(an RRT action is a push-steered one, not random); 0 = the paper
    contact_tolerance: 0.02                # m: at a box's back this close to the push line, keep pushing (0 = back off)
    push_rollouts: 8                       # greedy push sequences tried in the model before the search (0 = the paper)
    push_rollout_steps: 80                 # the longest one, per object to push
    shortcut: true                         # straighten free-space pusher moves (checked with the model)
    border_slack: 0.0                      # m: objects seen past the border margin may go this much further out
    border_drift: false                    # keep children whose border violation is only the model's drift
    moving_margin: 0.0                     # m: a box a step moves is kept this much further from the border
    push_detour: false                     # push rollouts take a box round another in its way
    reuse_plan: true                       # a replan starts from the rest of the old plan
    goal_margin: 0.02                      # m: plan for goal regions shrunk by this
    hold_margin: 0.005                     # m: while another box is out, one this far inside counts as placed
    box_order: together                    # or nearest_first: one box per plan, the placed ones held
    place_pusher: true                     # pusher node at the commanded pose, not where the images put it
    replan_threshold: 0.025                # m
    max_replans: 20
    max_observation_age_s: 5.0
    max_speed: 0.2                         # m/s: a faster command is held (the cell rejects > 0.25 m/s)
    max_command_rate_hz: 20.0
    command_settle_s: 0.4                  # raise it if the robot takes longer to reach a target
    observation_timeout_s: 2.0
    pusher_tolerance: 0.005                # m
    workspace_min: [-0.2, -0.2]
    workspace_max: [0.2, 0.2]
    workspace_margin: 0.0
    push_height: 0.045
    max_step: 0.0195                       # m: nerfdyn_common.cell.PLANNER_MAX_STEP (the cell's 2 cm less a margin)
    device: cpu                            # cpu | cuda | cuda:N
    num_threads: 0
    bf16: "off"                            # off | on | auto (on where the CPU has AVX512-BF16 or AMX)
    diagnostics_period: 1.0
    warn_period: 5.0
