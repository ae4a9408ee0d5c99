"""Test-side helpers: the process launcher (``nerfdyn_common.processes``) and a graph client node."""

from __future__ import annotations

import time

from nerfdyn_common.processes import Proc, RosGraph, executable, unique_domain_id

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

    def call(self, srv_type, service: str, request, timeout: float = 10.0):
        """Call ``service`` and return its response (AssertionError if it is missing or does not answer)."""
        client = self.node.create_client(srv_type, service)
        try:
            end = time.monotonic() + timeout
            while not client.service_is_ready():
                if time.monotonic() > end:
                    raise AssertionError(f'service {service} not available within {timeout} s')
                self.executor.spin_once(timeout_sec=0.05)
            future = client.call_async(request)
            self.spin_until(future.done, max(end - time.monotonic(), 1.0), f'the response of {service}')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set_parameters(self, node_name: str, values: dict, timeout: float = 10.0) -> list:
        """Set parameters of a running node through its ``<node>/set_parameters`` service.

        ``values``: name → value (typed like ``rclpy.parameter.Parameter``; give an empty string array
        as ``(Parameter.Type.STRING_ARRAY, [])``). Returns the ``SetParametersResult`` list.
        """
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        params = []
        for name, value in values.items():
            if isinstance(value, tuple) and len(value) == 2 and isinstance(value[0], Parameter.Type):
                params.append(Parameter(name, value[0], value[1]).to_parameter_msg())
            else:
                params.append(Parameter(name, value=value).to_parameter_msg())
        service = f'{node_name.rstrip("/")}/set_parameters'
        if not service.startswith('/'):
            service = '/' + service
        return list(self.call(SetParameters, service, SetParameters.Request(parameters=params), timeout).results)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self._rclpy.shutdown(context=self.context)
