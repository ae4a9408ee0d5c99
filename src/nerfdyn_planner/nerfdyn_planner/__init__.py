"""nerfdyn_planner: latent-space RRT, MPC, safety envelope, planner_node."""
