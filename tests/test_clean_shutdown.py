"""Clean shutdown (issue 20): every node and CLI, stopped at random moments of its work, exits 0 with no traceback.

The batch commands (datagen, train_autoencoder, train_dynamics, plan_benchmark) are stopped mid-work too, and what
they had done is on disk afterwards: finished episodes, the checkpoint of the step reached, the finished tasks.

A stop is SIGINT to the process's group (what Ctrl-C and the launchers send), SIGINT twice (a terminal's
Ctrl-C under ``ros2 launch`` sends two, the terminal's and launch's; the second lands in the clean-up), or
SIGTERM (launch's escalation). sim_node and mask_node are stopped 5 times each, model_node mid-encode and
planner_node mid-plan 2 times each (5 times under ``-m slow``), record and replay 3 times each; then the whole
graph through the pip launcher, SIGINT to the launcher's whole group and a second one while it stops. Real
processes in an isolated graph (tests/conftest.py: own ROS_DOMAIN_ID, localhost discovery, ROS_HOME in tmp).
The exit codes are printed (``-s``) for the record.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
import signal
import subprocess
import time

import pytest
from mcap.reader import make_reader
from std_msgs.msg import Float32MultiArray

from rosproc import Proc, RosGraph, executable

SIM_ARGS = ('--ros-args', '-p', 'rate_hz:=10.0', '-p', 'image_width:=64', '-p', 'image_height:=64')
# The sequence of stops for a node stopped n times: every kind comes early.
KINDS = ('int', 'int_twice', 'term', 'int', 'int_twice')
SIGNALS = {'int': (signal.SIGINT,), 'int_twice': (signal.SIGINT, signal.SIGINT), 'term': (signal.SIGTERM,)}
EXIT_TIMEOUT_S = 30.0


def _stop(proc: Proc, kind: str, rng: random.Random) -> int:
    """Stop ``proc`` with the signal(s) of ``kind`` to its group, a second one 20-300 ms after the first; its code."""
    first, *more = SIGNALS[kind]
    proc.send_signal(first)
    for sig in more:
        time.sleep(rng.uniform(0.02, 0.3))
        proc.send_signal(sig)
    try:
        return proc.popen.wait(EXIT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.popen.wait(5)
        raise AssertionError(f'{proc.name} still ran {EXIT_TIMEOUT_S:g} s after {kind}; log:\n{proc.log()}') from None


def _assert_clean(stops: list[tuple[str, int, Proc]]) -> None:
    """Every stop exit code 0 and no traceback in any log; the codes printed."""
    name = stops[0][2].name
    print(f'{name}: ' + ', '.join(f'{kind} -> {code}' for kind, code, _ in stops))
    for kind, code, proc in stops:
        assert code == 0 and 'Traceback' not in proc.log(), f'{name} after {kind}: exit code {code}; log:\n{proc.log()}'


def _start_sim(graph: RosGraph) -> Proc:
    sim = graph.start('nerfdyn_sim', 'sim_node', *SIM_ARGS)
    graph.wait_for_log(sim, 'cell ready', timeout=60)
    return sim


def _start_sim_and_mask(graph: RosGraph) -> None:
    _start_sim(graph)
    graph.wait_for_log(graph.start('nerfdyn_perception', 'mask_node'), 'mask_node ready', timeout=60)


def test_sim_node_stops_cleanly(ros_graph):
    rng = random.Random(20)
    stops = []
    for kind in KINDS:
        sim = _start_sim(ros_graph)
        time.sleep(rng.uniform(0.05, 1.0))    # rendering and publishing 4 views at 10 Hz
        stops.append((kind, _stop(sim, kind, rng), sim))
    _assert_clean(stops)


def test_mask_node_stops_cleanly(ros_graph):
    rng = random.Random(21)
    _start_sim(ros_graph)
    stops = []
    for kind in KINDS:
        mask = ros_graph.start('nerfdyn_perception', 'mask_node')
        ros_graph.wait_for_log(mask, 'mask_node ready', timeout=60)
        time.sleep(rng.uniform(0.3, 1.5))     # labelling 40 images a second
        stops.append((kind, _stop(mask, kind, rng), mask))
    _assert_clean(stops)


def _stop_model_mid_encode(graph: RosGraph, client, kinds: tuple[str, ...]) -> None:
    rng = random.Random(22)
    _start_sim_and_mask(graph)
    latents: list[Float32MultiArray] = []
    client.node.create_subscription(Float32MultiArray, '/nerfdyn/latents', latents.append, 10)
    stops = []
    for kind in kinds:
        # 20 Hz is more than it can encode: it encodes back to back, so any moment is mid-encode
        model = graph.start('nerfdyn_model', 'model_node', '--ros-args', '-p', 'num_threads:=1',
                            '-p', 'max_rate_hz:=20.0')
        graph.wait_for_log(model, 'model_node ready', timeout=90)
        seen = len(latents)
        client.spin_until(lambda s=seen: len(latents) >= s + 2, timeout=60, what='two encodings')
        time.sleep(rng.uniform(0.0, 0.3))
        stops.append((kind, _stop(model, kind, rng), model))
    _assert_clean(stops)


def _stop_planner_mid_plan(graph: RosGraph, kinds: tuple[str, ...]) -> None:
    rng = random.Random(23)
    _start_sim_and_mask(graph)
    stops = []
    for kind in kinds:
        # a plan of up to 5 s; the cycle in flight is aborted within one model call on a stop
        planner = graph.start('nerfdyn_planner', 'planner_node', '--ros-args', '-p', 'num_threads:=1',
                              '-p', 'max_seconds:=5.0', '-p', 'max_samples:=100000')
        graph.wait_for_log(planner, 'planning: planning from the observation', timeout=120)
        time.sleep(rng.uniform(0.2, 2.0))
        stops.append((kind, _stop(planner, kind, rng), planner))
    _assert_clean(stops)


# A model_node or planner_node stop costs ~10 s here (2 busy cores): 2 in the default suite, a second SIGINT
# (after a first) and a SIGTERM, which covers every kind; 5 under -m slow.
def test_model_node_stops_cleanly_mid_encode(ros_graph, graph_client):
    _stop_model_mid_encode(ros_graph, graph_client, ('int_twice', 'term'))


def test_planner_node_stops_cleanly_mid_plan(ros_graph):
    _stop_planner_mid_plan(ros_graph, ('int_twice', 'term'))


@pytest.mark.slow
def test_model_node_stops_cleanly_mid_encode_5_times(ros_graph, graph_client):
    _stop_model_mid_encode(ros_graph, graph_client, KINDS)


@pytest.mark.slow
def test_planner_node_stops_cleanly_mid_plan_5_times(ros_graph):
    _stop_planner_mid_plan(ros_graph, KINDS)


def test_record_and_replay_stop_cleanly_and_record_keeps_every_message(ros_graph):
    rng = random.Random(24)
    _start_sim(ros_graph)
    stops, bags = [], []
    for k, kind in enumerate(('int_twice', 'term', 'int')):
        bag = ros_graph.tmp / f'rec{k}'
        rec = ros_graph.start('nerfdyn_sim', 'record', '--out', str(bag))
        ros_graph.wait_for_log(rec, 'record: first message', timeout=30)
        time.sleep(rng.uniform(0.5, 1.5))
        stops.append((kind, _stop(rec, kind, rng), rec))
        bags.append((bag, rec))
    _assert_clean(stops)
    for bag, rec in bags:   # every message handed to a callback is in the bag, which opens cleanly
        closed = re.search(r'record: closed \S+: (\d+) messages', rec.log())
        assert closed, rec.log()
        with open(next(bag.glob('*.mcap')), 'rb') as f:
            assert make_reader(f).get_summary().statistics.message_count == int(closed.group(1)) > 0

    stops = []
    for kind in ('int_twice', 'term', 'int'):
        replay = ros_graph.start('nerfdyn_sim', 'replay', str(bags[0][0]), '--loop', '--delay', '0.2')
        ros_graph.wait_for_log(replay, 'replay: playing', timeout=30)
        time.sleep(rng.uniform(0.2, 1.5))
        stops.append((kind, _stop(replay, kind, rng), replay))
    _assert_clean(stops)
    for _, _, replay in stops:
        assert 'replay: published' in replay.log(), replay.log()


def test_the_pip_launcher_stops_the_whole_graph_cleanly(tmp_path):
    """sim_demo.launch.yaml (all four nodes), SIGINT to the launcher's whole group mid-plan, and a second one
    (the launcher then skips its wait and sends SIGTERM to whatever still stops)."""
    graph = RosGraph(tmp_path)   # env only: unique ROS_DOMAIN_ID, LOCALHOST discovery, ROS_HOME in tmp
    log = tmp_path / 'launcher.out'
    with open(log, 'wb') as out:
        launcher = subprocess.Popen([executable('nerfdyn_bringup', 'launch'), 'nerfdyn_bringup', 'sim_demo.launch.yaml',
                                     '--log-dir', str(tmp_path / 'logs')],
                                    env=graph.env, stdout=out, stderr=subprocess.STDOUT, cwd=tmp_path,
                                    start_new_session=True)
    children: dict[str, int] = {}
    try:
        end = time.monotonic() + 180
        while time.monotonic() < end and launcher.poll() is None:
            text = log.read_text(errors='replace')
            if '[model_node]' in text and 'model_node ready' in text and 'planning: planning from' in text:
                break
            time.sleep(0.1)
        text = log.read_text(errors='replace')
        assert 'planning: planning from' in text and 'model_node ready' in text, text
        children = {m.group(1): int(m.group(2)) for m in re.finditer(r'started (\S+) \(pid (\d+)\)', text)}
        assert set(children) == {'sim_node', 'mask_node', 'model_node', 'planner_node'}, text
        time.sleep(random.Random(25).uniform(0.2, 1.5))
        os.killpg(launcher.pid, signal.SIGINT)   # the whole group: the launcher forwards to its nodes' groups
        time.sleep(0.3)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(launcher.pid, signal.SIGINT)   # a second Ctrl-C while they stop
        rc = launcher.wait(timeout=60)
        text = log.read_text(errors='replace')
        codes = {name: re.search(rf'stopped {name}: (.*)', text) for name in children}
        print('launcher:', rc, {name: m.group(1) if m else None for name, m in codes.items()})
        assert rc == 0, text
        for name in children:
            assert f'stopped {name}: exit code 0' in text, text
        assert 'Traceback' not in text, text
    finally:
        if launcher.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait(5)
        for pid in children.values():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)


# --- the batch commands: a stop keeps the work done and says how to go on --------------------------------------

def _wait_for(predicate, timeout: float, proc: Proc, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.running():
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f'{proc.name}: no {what} within {timeout:g} s; log:\n{proc.log()}')


def _complete_episodes(out) -> list[str]:
    return sorted(p.name for p in out.glob('episode_*') if p.is_dir())


def test_datagen_stopped_keeps_finished_episodes_and_resume_makes_the_same_set(tmp_path):
    """Two workers, a double Ctrl-C once the first episodes are out: the finished bags stay, the unfinished ones
    go, and ``--resume`` generates the rest; every bag then equals the one an uninterrupted run writes."""
    graph = RosGraph(tmp_path)
    out, args = tmp_path / 'set', ('--objects', '2', '--seed', '7', '--max-steps', '8', '--quiet')
    gen = graph.start('nerfdyn_sim', 'datagen', '--out', str(out), '--episodes', '400', '--workers', '2', *args)
    _wait_for(lambda: len(_complete_episodes(out)) >= 2, 120, gen, 'finished episode')
    _assert_clean([('int_twice', _stop(gen, 'int_twice', random.Random(3)), gen)])
    kept = _complete_episodes(out)
    assert 2 <= len(kept) < 400 and 'datagen: stopped;' in gen.log(), gen.log()
    assert not (out / '.partial').exists(), 'the unfinished episodes are removed'
    rest = graph.start('nerfdyn_sim', 'datagen', '--out', str(out), '--episodes', '12', '--workers', '2', '--resume',
                       *args)
    assert rest.popen.wait(120) == 0, rest.log()
    assert set(_complete_episodes(out)) >= {f'episode_{i:05d}' for i in range(12)}
    once = tmp_path / 'once'   # the reference: the same episodes in one run
    ref = graph.start('nerfdyn_sim', 'datagen', '--out', str(once), '--episodes', '12', '--workers', '1', *args)
    assert ref.popen.wait(120) == 0, ref.log()
    for name in _complete_episodes(once):   # the messages (the sidecar names each run's own --out)
        assert _messages(out / name) == _messages(once / name), name


def _messages(bag) -> list[tuple[str, int, bytes]]:
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        return [(ch.topic, msg.log_time, msg.data) for _, ch, msg in make_reader(f).iter_messages()]


@pytest.fixture(scope='module')
def small_set(tmp_path_factory):
    """Three short two-box episodes for the training commands."""
    from nerfdyn_sim.datagen import DatagenConfig, generate

    out = tmp_path_factory.mktemp('batch') / 'set'
    generate(DatagenConfig(out=str(out), num_objects=2, episodes=3, seed=11, max_steps=8, workers=1), progress=False)
    return out


def test_train_autoencoder_stopped_saves_its_step_and_resume_goes_on(tmp_path, small_set):
    graph = RosGraph(tmp_path)
    out = tmp_path / 'ae'
    common = ('--data', str(small_set), '--out', str(out), '--checkpoint-every', '100000', '--holdout-frames', '2',
              '--preview-every', '100000', '--log-every', '1', '--threads', '1', '--quiet')
    train = graph.start('nerfdyn_model', 'train_autoencoder', *common, '--steps', '100000')
    graph.wait_for_log(train, 'train_autoencoder: config', timeout=120)
    time.sleep(3.0)   # some steps
    _assert_clean([('int', _stop(train, 'int', random.Random(4)), train)])
    stopped = re.search(r'train_autoencoder: stopped at step (\d+)', train.log())
    assert stopped, train.log()
    step = int(stopped.group(1))
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['step'] == step and not metrics['final']
    resumed = graph.start('nerfdyn_model', 'train_autoencoder', *common, '--steps', str(step + 2), '--resume')
    assert resumed.popen.wait(180) == 0, resumed.log()
    assert json.loads((out / 'metrics.json').read_text())['step'] == step + 2


def test_train_dynamics_stopped_writes_the_weights_it_reached(tmp_path, small_set):
    graph = RosGraph(tmp_path)
    out = tmp_path / 'dyn'
    train = graph.start('nerfdyn_model', 'train_dynamics', '--data', str(small_set), '--cache', str(tmp_path / 'cache'),
                        '--out', str(out), '--steps', '100000', '--batch', '8', '--threads', '1', '--quiet')
    graph.wait_for_log(train, 'training pairs', timeout=180)
    time.sleep(2.0)
    _assert_clean([('term', _stop(train, 'term', random.Random(5)), train)])
    stopped = re.search(r'train_dynamics: stopped at step (\d+)', train.log())
    assert stopped, train.log()
    from nerfdyn_model.checkpoint import load_dynamics

    _, extra = load_dynamics(out / 'dynamics.pt')
    assert extra['steps'] == int(stopped.group(1))


def test_plan_benchmark_stopped_keeps_the_finished_tasks(tmp_path):
    graph = RosGraph(tmp_path)
    out = tmp_path / 'bench'
    bench = graph.start('nerfdyn_planner', 'plan_benchmark', '--objects', '1', '--tasks', '50', '--configs', 'full',
                        '--max-samples', '48', '--max-seconds', '2', '--max-pushes', '2', '--pushes-per-box', '3',
                        '--max-cycles', '4', '--max-replans', '2', '--quiet', '--out', str(out))
    _wait_for(lambda: (out / 'plan_benchmark.json').is_file(), 240, bench, 'finished task')
    _assert_clean([('int_twice', _stop(bench, 'int_twice', random.Random(6)), bench)])
    tasks = json.loads((out / 'plan_benchmark.json').read_text())['tasks']
    assert 1 <= len(tasks) < 50 and 'plan_benchmark: stopped in task' in bench.log(), bench.log()
