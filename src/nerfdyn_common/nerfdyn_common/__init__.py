"""nerfdyn_common: the cell's contracts and what every node shares; no torch, no pybullet, no other nerfdyn package.

- ``topics``: topic names, frames, QoS classes; ``cell``: the cell's constants (workspace, push height, step,
  pusher radius); ``calibration``: the calibration file (one reader, one writer) and the camera class;
  ``commands``: command limits and validation; ``latents``: the ``/nerfdyn/latents`` layout; ``status``: the
  /diagnostics levels, planner states, end reasons and keys.
- ``node_runner`` (one ``main()`` with a clean stop, shutdown-safe publishers), ``node_kit`` (parameter
  tables, warnings, the calibration wait, the diagnostics publisher), ``speed_limits``, ``time_jumps``.
- ``messages``, ``bag``, ``dataset``: the cell's messages and the MCAP bag writer and reader (rosbags, mcap);
  ``processes``: process groups for the launcher, the demo and the graph tests.
"""
