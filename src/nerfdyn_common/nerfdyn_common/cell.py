"""The cell's constants, each defined once: the simulator, the planner, the tasks and the YAML configs use these.

World frame (``nerfdyn_common.topics.WORLD_FRAME``): meters, origin at the workspace center on the table top,
z up. A test checks every shipped YAML config against these values.
"""

from __future__ import annotations

# The workspace box X: 40 x 40 cm on the table top (the paper's), 10 cm high.
WORKSPACE_MIN: tuple[float, float, float] = (-0.2, -0.2, 0.0)
WORKSPACE_MAX: tuple[float, float, float] = (0.2, 0.2, 0.1)
WORKSPACE_XY: tuple[tuple[float, float], tuple[float, float]] = (WORKSPACE_MIN[:2], WORKSPACE_MAX[:2])

PUSHER_RADIUS = 0.015       # m, the cylindrical pusher
PUSH_HEIGHT = 0.045         # z of the pusher's center while pushing: its bottom 5 mm above the table
MAX_STEP = 0.02             # longest pusher move (m, xy) the cell accepts from its last accepted command

# The planner steps a little shorter than the cell allows: its envelope measures a step from the measured
# pusher pose, which may lie up to this far from the cell's last target, and the cell measures from that
# target; with the margin a planned step is never rejected by the cell.
PLANNER_STEP_MARGIN = 0.0005
PLANNER_MAX_STEP = round(MAX_STEP - PLANNER_STEP_MARGIN, 6)   # 0.0195 m: also the LS-RRT's action step
