# planner_node's parameters with their defaults (ROS 2 params-file format):
#   ros2 run nerfdyn_planner planner_node --ros-args --params-file \
#     $(ros2 pkg prefix nerfdyn_planner)/share/nerfdyn_planner/config/planner_node.yaml
# All are read-only and validated at start-up (a bad value stops the node with exit code 2).
planner_node:
  ros__parameters:
    checkpoint_path: ''                    # '' = the shipped autoencoder (nerfdyn_model models/default/autoencoder.pt)
    dynamics_path: ''                      # '' = the shipped dynamics (models/default/dynamics_full.pt)
    calibration_path: ''                   # '' = $ROS_HOME/nerfdyn/calibration.yaml (sim_node writes it)
    object_table_path: ''                  # '' = the packaged table; must be the one mask_node uses
    task_path: ''                          # '' = share/nerfdyn_planner/config/tasks/two_box_sorting.yaml
    autostart: true                        # false: paused until ~/enable true
    labels_topic: /{camera}/object_labels  # mask_node's output, {camera} = calibration camera name
    pusher_pose_topic: /sim/pusher_pose    # measured pusher pose (PoseStamped, frame world); the robot bridge's on a real cell
    sync_slop_s: 0.01                      # stamp spread allowed within one multi-view observation
    # LS-RRT and MPC
    max_samples: 3000                      # tree size budget per plan
    max_seconds: 30.0                      # time budget per plan
    rrt_batch: 16                          # expansions per batched model call
    seed: 0
    steer: 0.9                             # P(an RRT action is a push-steered one, not random); 0 = the paper
    contact_tolerance: 0.02                # m: at a box's back this close to the push line, keep pushing (0 = back off)
    push_rollouts: 8                       # greedy push sequences tried in the model before the search (0 = the paper)
    push_rollout_steps: 80                 # the longest one, per object to push
    shortcut: true                         # straighten free-space pusher moves (checked with the model)
    border_slack: 0.0                      # m: objects seen past the border margin may go this much further out
    border_drift: false                    # keep children whose border violation is only the model's drift
    stuck_pushed_only: false               # a search stuck at its root searches again under pushed_only
    moving_margin: 0.0                     # m: a box a step moves is kept this much further from the border
    push_detour: false                     # push rollouts take a box round another in its way
    chain_guard: false                     # no step may let a box shove another into the border band
    placed_guard: false                    # ... nor shove a placed box out of its goal region
    reuse_plan: true                       # a replan starts from the rest of the old plan
    goal_margin: 0.02                      # m: plan for goal regions shrunk by this
    hold_margin: 0.005                     # m: while another box is out, one this far inside counts as placed
    box_order: together                    # or nearest_first: one box per plan, the placed ones held
    place_pusher: true                     # pusher node at the commanded pose, not where the images put it
    replan_threshold: 0.025                # m: replan when an observed center is this far from the plan's
    border_replan: 0.0                     # m: replan when a box is this much deeper in the border band than planned
    max_replans: 20                        # plans per task before giving up (end_reason replan_budget_spent)
    # task budgets; a *_per_box value > 0 scales with the boxes the task places, the fixed one its floor
    plans_per_box: 0                       # plans per box (0 = max_replans)
    max_failed_executions: 0               # give up after the plan failed to execute this often (paper: 10; 0 = off)
    max_pushes: 0                          # commands per task (0 = no limit)
    pushes_per_box: 0                      # commands per box (0 = max_pushes)
    max_task_seconds: 0.0                  # wall time per task from its first cycle (0 = no limit)
    task_seconds_per_box: 0.0              # wall time per box (0 = max_task_seconds)
    # timing
    max_observation_age_s: 5.0             # no command from an older observation (a cycle takes 0.5-2 s here)
    max_speed: 0.2                         # m/s: a faster command is held (the cell rejects > 0.25 m/s)
    max_command_rate_hz: 20.0
    command_settle_s: 0.4                  # observations stamped earlier after a command are dropped
    observation_timeout_s: 2.0             # pause when no complete observation came for this long
    pusher_tolerance: 0.005                # m: settled pusher this far from its command -> re-anchor, replan
    # safety envelope (world frame, meters); the cell's values are nerfdyn_common.cell (a test checks these)
    workspace_min: [-0.2, -0.2]
    workspace_max: [0.2, 0.2]
    workspace_margin: 0.0                  # commands stay this far inside the workspace
    push_height: 0.045                     # z of the pusher center while pushing
    max_step: 0.0195                       # cell.PLANNER_MAX_STEP: the cell's 0.02 less a margin; also the RRT step
    device: cpu                            # cpu | cuda | cuda:N
    num_threads: 0                         # torch CPU threads, 0 = torch default
    bf16: "off"                            # off | on | auto (on where the CPU has AVX512-BF16 or AMX)
    time_jump_tolerance_s: 1.0   # s; stamps this much older than the newest (or /clock going back): start afresh
    diagnostics_period: 1.0
    warn_period: 5.0
