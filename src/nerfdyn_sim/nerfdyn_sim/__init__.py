"""nerfdyn_sim: pybullet pushing cell, cameras, datagen, sim_node, record/replay tools."""
