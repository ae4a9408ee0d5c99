"""Graph-level test fixtures: isolated ROS 2 graphs with real node processes."""

from __future__ import annotations

import pytest

from rosproc import GraphClient, RosGraph


@pytest.fixture
def ros_graph(tmp_path):
    """An isolated graph (own domain id, localhost discovery, ROS_HOME in tmp); stops its processes."""
    graph = RosGraph(tmp_path)
    graph.apply_to_this_process()
    yield graph
    graph.stop_all()


@pytest.fixture
def graph_client(ros_graph):
    """An rclpy node of the test process in the graph's domain."""
    client = GraphClient(ros_graph)
    yield client
    client.close()
