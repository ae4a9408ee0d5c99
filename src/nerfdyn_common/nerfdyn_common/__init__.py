"""nerfdyn_common: what every node shares (the node runner with a clean stop, shutdown-safe publishing).

Depends on rclpy only: no torch, no pybullet, no other nerfdyn package.
"""
