"""Test-side helpers: the process launcher (``nerfdyn_sim.processes``) and a graph client node."""

from __future__ import annotations

import time

from nerfdyn_sim.processes import Proc, RosGraph, executable, unique_domain_id

__all__ = ['GraphClient', 'Proc', 'RosGraph', 'executable', 'unique_domain_id']


class GraphClient:
    """An rclpy node of the test process inside a ``RosGraph`` (own context, own executor)."""

    def __init__(self, graph: RosGraph, name: str = 'nerfdyn_test'):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=graph.domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def spin_until(self, predicate, timeout: float, what: str = 'condition') -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return
            self.executor.spin_once(timeout_sec=0.02)
        if not predicate():
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)
