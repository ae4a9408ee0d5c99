"""node_kit.steady_timer: housekeeping timers keep firing under use_sim_time while /clock stands still."""

from __future__ import annotations

from rclpy.parameter import Parameter

from nerfdyn_common import node_kit as kit
from rosproc import GraphClient


def test_steady_timer_fires_while_sim_time_stands_still(ros_graph):
    client = GraphClient(ros_graph, name='steady_timer_test')
    try:
        node = client.node
        node.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, True)])   # no /clock is published
        fired = {'steady': 0, 'ros': 0}
        kit.steady_timer(node, 0.05, lambda: fired.__setitem__('steady', fired['steady'] + 1))
        node.create_timer(0.05, lambda: fired.__setitem__('ros', fired['ros'] + 1))
        client.spin_until(lambda: fired['steady'] >= 5, timeout=5.0, what='5 steady-clock ticks')
        assert fired['ros'] == 0, 'a ROS-clock timer ticked although sim time never moved'
    finally:
        client.close()
