"""nerfdyn_perception: color-threshold object masks, calibration, multi-view synchronizer, mask_node."""
