"""``replay --loop`` (with and without ``--clock``) into mask_node + model_node as real processes over DDS.

A tiny datagen bag (64 x 64, 2 boxes, 6 frames 0.25 s apart) is replayed twice over at half speed. When
the loop starts over, the stamps (and with ``--clock`` the nodes' /clock) jump back; the nodes must start
afresh instead of dropping every later observation as late: every frame of every pass is encoded, the
second pass's latents equal the first's, and model_node counts the jump (``time_jumps``) once per loop.
``--restamp`` (stamps moved onto the current time) is checked too. Uses tests/conftest.py's fixtures.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float32MultiArray

from nerfdyn_common.latents import parse_latents
from nerfdyn_perception.image_codec import stamp_ns
from nerfdyn_sim.datagen import DatagenConfig, generate

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
FRAMES = 6
RATE = 0.5
PASSES = 2


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('replay_bag')
    generate(DatagenConfig(out=str(out), num_objects=2, episodes=1, seed=5, max_steps=FRAMES - 1, width=64,
                           height=64), progress=False)
    return out / 'episode_00000'


class Encodings:
    """model_node's outputs in arrival order: stamp and (names, latents) per encoding, its diagnostics."""

    def __init__(self, node) -> None:
        self.stamps: list[int] = []
        self.latents: list[tuple[list[str], np.ndarray]] = []
        self.status: dict[str, str] = {}
        self.matched_by_jumps: dict[int, int] = {}   # time_jumps -> the latest sync_matched reported with it
        node.create_subscription(PoseArray, '/nerfdyn/object_centers',
                                 lambda m: self.stamps.append(stamp_ns(m.header.stamp)), RELIABLE)
        node.create_subscription(Float32MultiArray, '/nerfdyn/latents', self._on_latents, RELIABLE)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)

    def _on_latents(self, m: Float32MultiArray) -> None:
        self.latents.append(parse_latents([(d.label, d.size, d.stride) for d in m.layout.dim], m.data,
                                          m.layout.data_offset))

    def _on_diagnostics(self, arr: DiagnosticArray) -> None:
        for s in arr.status:
            if s.name == 'model_node':
                self.status = {kv.key: kv.value for kv in s.values}
                if 'time_jumps' in self.status:
                    self.matched_by_jumps[int(self.status['time_jumps'])] = int(self.status['sync_matched'])

    def sync_matched_per_pass(self) -> list[int]:
        """Observations matched in each pass, from the last report before each jump (one every 0.25 s)."""
        totals = [self.matched_by_jumps.get(k, 0) for k in range(max(self.matched_by_jumps, default=-1) + 1)]
        return [b - a for a, b in zip([0, *totals], totals, strict=False)]

    def passes(self) -> list[list[int]]:
        """Encoding indices split where the stamps go back (a new pass)."""
        out: list[list[int]] = []
        for i, t in enumerate(self.stamps):
            if not out or t <= self.stamps[out[-1][-1]]:
                out.append([])
            out[-1].append(i)
        return out


def _replay_into_graph(ros_graph, graph_client, bag: Path, replay_args: list[str], sim_time: bool) -> dict:
    calibration = ros_graph.tmp / 'calibration.yaml'
    calibration.write_text(yaml.safe_dump(yaml.safe_load((bag / 'nerfdyn.yaml').read_text())['calibration']))
    common = ['-p', f'calibration_path:={calibration}', '-p', f'use_sim_time:={str(sim_time).lower()}']
    mask = ros_graph.start('nerfdyn_perception', 'mask_node', '--ros-args', *common)
    model = ros_graph.start('nerfdyn_model', 'model_node', '--ros-args', *common, '-p', 'num_threads:=1',
                            '-p', 'max_rate_hz:=50.0', '-p', 'render_enabled:=false', '-p', 'diagnostics_period:=0.25')
    ros_graph.wait_for_log(mask, 'mask_node ready')
    ros_graph.wait_for_log(model, 'model_node ready', timeout=60)
    out = Encodings(graph_client.node)
    # --delay: every subscription of both nodes matched before the first frame (3 s lost the first frame of
    # the first pass in 3 of 5 fresh-clone runs on a loaded 2-core machine; 6 s: 9 of 9 passed)
    replay = ros_graph.start('nerfdyn_sim', 'replay', str(bag), '--loop', '--rate', str(RATE),
                             '--wait-for-subscriber', '10', '--delay', '6.0', *replay_args)
    end = time.monotonic() + 90
    while f'pass {PASSES} done' not in replay.log():   # then stop, before the next pass starts
        graph_client.spin_for(0.05)
        assert time.monotonic() < end and replay.running(), replay.log()
    assert replay.stop() == 0, replay.log()
    graph_client.spin_until(lambda: len(out.stamps) >= PASSES * FRAMES, timeout=20,
                            what=f'{PASSES * FRAMES} encodings')
    graph_client.spin_for(0.6)            # a diagnostics report after the last encoding
    for proc in (model, mask):
        assert proc.stop() == 0 and 'Traceback' not in proc.log(), proc.log()
    return {'encodings': out, 'sync_matched_per_pass': out.sync_matched_per_pass(), 'status': out.status,
            'model_log': model.log()}


def _check_passes(result: dict, restamped: bool = False) -> list[int]:
    out: Encodings = result['encodings']
    passes = out.passes() if not restamped else [list(range(k * FRAMES, (k + 1) * FRAMES)) for k in range(PASSES)]
    per_pass = [len(p) for p in passes]
    assert len(passes) >= PASSES and all(n == FRAMES for n in per_pass[:PASSES]), per_pass
    first, second = passes[0], passes[1]
    if not restamped:
        assert [out.stamps[i] for i in first] == [out.stamps[i] for i in second]
    for i, j in zip(first, second, strict=True):
        names_a, za = out.latents[i]
        names_b, zb = out.latents[j]
        assert names_a == names_b and np.array_equal(za, zb), (names_a, names_b, np.abs(za - zb).max())
    # every matched observation encoded (under use_sim_time the report timer stops with /clock: no final count)
    assert len(out.stamps) == PASSES * FRAMES and result['status']['encodings'] == result['status']['sync_matched']
    assert int(result['status']['time_jumps']) == (0 if restamped else PASSES - 1), result['status']
    assert result['status']['errors'] == '0', result['status']
    return per_pass


def test_looped_replay_encodes_every_pass_alike(ros_graph, graph_client, bag):
    result = _replay_into_graph(ros_graph, graph_client, bag, [], sim_time=False)
    per_pass = _check_passes(result)
    assert result['model_log'].count('synchronizing afresh') == PASSES - 1
    print(f'replay --loop: encodings per pass {per_pass}, sync_matched per pass {result["sync_matched_per_pass"]}')


def test_looped_replay_with_clock_and_sim_time(ros_graph, graph_client, bag):
    result = _replay_into_graph(ros_graph, graph_client, bag, ['--clock'], sim_time=True)
    per_pass = _check_passes(result)
    print(f'replay --loop --clock: encodings per pass {per_pass}, sync_matched per pass '
          f'{result["sync_matched_per_pass"]}')


@pytest.mark.slow
def test_looped_replay_restamped(ros_graph, graph_client, bag):
    result = _replay_into_graph(ros_graph, graph_client, bag, ['--restamp'], sim_time=False)
    out: Encodings = result['encodings']
    assert all(b > a for a, b in zip(out.stamps, out.stamps[1:], strict=False))   # no jump: time goes on
    _check_passes(result, restamped=True)
