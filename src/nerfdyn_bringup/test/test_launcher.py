"""``launcher``: the CLI (``--print``, ``--show-args``, errors) and the supervisor, with tiny shell scripts as
processes (no ROS): output prefixes, Ctrl-C, SIGTERM/SIGKILL escalation, exit-on-failure, on_exit."""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import textwrap
import threading
import time
from pathlib import Path

import pytest

from nerfdyn_bringup.launch_file import StaticIndex, resolve
from nerfdyn_bringup.launcher import Supervisor, main
from nerfdyn_common.processes import executable

SCRIPTS = {
    # a well-behaved node: says it is ready, exits 0 on SIGINT
    'talker': 'trap "echo bye; exit 0" INT\necho ready\necho "to stderr" >&2\nwhile :; do sleep 0.05; done\n',
    'stubborn': 'trap "" INT\necho ready\nwhile :; do sleep 0.05; done\n',            # needs SIGTERM
    'immortal': 'trap "" INT TERM\necho ready\nwhile :; do sleep 0.05; done\n',       # needs SIGKILL
    'failer': 'echo failing\nsleep 0.3\nexit 3\n',
    'quick': 'echo done\nexit 0\n',
    # leaves a helper behind in its process group and exits
    'leaver': 'sleep 30 &\necho $! > "$LEAVER_PID_FILE"\necho ready\nsleep 0.3\nexit 0\n',
}


@pytest.fixture
def index(tmp_path) -> StaticIndex:
    prefix = tmp_path / 'install' / 'fake'
    (prefix / 'lib' / 'fake').mkdir(parents=True)
    for name, body in SCRIPTS.items():
        f = prefix / 'lib' / 'fake' / name
        f.write_text('#!/bin/sh\n' + body)
        f.chmod(0o755)
    broken = prefix / 'lib' / 'fake' / 'broken'
    broken.write_text('#!/nonexistent/interpreter\n')
    broken.chmod(0o755)
    return StaticIndex({'fake': prefix})


def alive(pid: int) -> bool:
    """Running (a zombie whose parent is gone counts as gone)."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != 'Z'


def run_plan(tmp_path, index, body, *, interrupt_after=None, **kwargs):
    path = tmp_path / 'test.launch.yaml'
    path.write_text(textwrap.dedent(body))
    plan = resolve(path, {}, index=index, environ={})
    out = io.StringIO()
    sup = Supervisor(plan, log_dir=tmp_path / 'logs', out=out, **kwargs)
    timer = None
    if interrupt_after is not None:   # a Ctrl-C from the terminal: SIGINT to the launcher itself
        timer = threading.Timer(interrupt_after, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
    t0 = time.monotonic()
    try:
        rc = sup.run()
    finally:
        if timer is not None:
            timer.cancel()
    return rc, out.getvalue(), time.monotonic() - t0, sup


def test_output_is_prefixed_and_logged_and_sigint_stops_everything(tmp_path, index):
    rc, out, elapsed, sup = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: talker, name: loud, output: screen}
          - node: {pkg: fake, exec: talker, name: quiet}
        """, interrupt_after=1.0)
    assert rc == 0, out
    assert '[loud] ready' in out and '[loud] to stderr' in out and '[loud] bye' in out
    assert '[quiet] to stderr' in out and '[quiet] ready' not in out   # output 'log': stderr only on screen
    assert 'received SIGINT: stopping loud, quiet (SIGINT)' in out
    assert 'stopped loud: exit code 0' in out and 'stopped quiet: exit code 0' in out
    assert 'ready' in (tmp_path / 'logs' / 'quiet.log').read_text()
    assert elapsed < 4
    assert not any(alive(r.popen.pid) for r in sup.running)


def test_a_failing_process_stops_the_others(tmp_path, index):
    rc, out, elapsed, _ = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: talker, output: screen}
          - node: {pkg: fake, exec: failer, output: screen}
        """)
    assert rc == 1, out
    assert re.search(r'failer \(pid \d+\) died: exit code 3', out), out
    assert 'failer failed; stopping the others' in out and 'stopped talker: exit code 0' in out
    assert 'failed: failer' in out
    assert elapsed < 4


def test_no_exit_on_failure_keeps_the_others_running(tmp_path, index):
    rc, out, _, _ = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: talker, output: screen}
          - node: {pkg: fake, exec: failer, output: screen}
        """, interrupt_after=1.5, exit_on_failure=False)
    assert rc == 1, out   # the failure still counts
    assert 'died: exit code 3' in out and 'received SIGINT: stopping talker (SIGINT)' in out


def test_on_exit_shutdown_and_delayed_processes(tmp_path, index):
    rc, out, _, _ = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: talker, output: screen}
          - timer:
              period: 0.5
              children:
                - node: {pkg: fake, exec: quick, output: screen, on_exit: shutdown}
          - timer:
              period: 30.0
              children:
                - node: {pkg: fake, exec: talker, name: never}
        """)
    assert rc == 0, out
    assert '[quick] done' in out and 'quick exited and has on_exit: shutdown' in out
    assert out.index('started talker') < out.index('started quick')
    assert 'started never' not in out


def test_escalation_to_sigterm_and_sigkill(tmp_path, index):
    rc, out, elapsed, sup = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: stubborn, output: screen}
          - node: {pkg: fake, exec: immortal, output: screen}
        """, interrupt_after=0.8, sigterm_timeout=0.5, sigkill_timeout=0.5)
    assert rc == 1, out   # something had to be SIGKILLed
    assert 'still running: stubborn, immortal; sending SIGTERM' in out
    assert 'still running: immortal; sending SIGKILL' in out
    assert 'stopped stubborn: killed by SIGTERM' in out and 'stopped immortal: killed by SIGKILL' in out
    assert elapsed < 5
    assert not any(alive(r.popen.pid) for r in sup.running)


def test_everything_exiting_by_itself_ends_the_launch(tmp_path, index):
    rc, out, _, _ = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: quick, name: one, output: screen}
          - node: {pkg: fake, exec: quick, name: two, output: screen}
        """)
    assert rc == 0 and 'all processes have exited' in out, out


def test_helpers_left_in_the_group_are_killed(tmp_path, index, monkeypatch):
    pid_file = tmp_path / 'helper.pid'
    monkeypatch.setenv('LEAVER_PID_FILE', str(pid_file))
    rc, out, _, _ = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: leaver, output: screen}
        """)
    assert rc == 0, out
    assert 'leaver: killed processes it left behind in its group' in out
    helper = int(pid_file.read_text())
    end = time.monotonic() + 2
    while alive(helper) and time.monotonic() < end:
        time.sleep(0.02)
    assert not alive(helper)


def test_a_process_that_cannot_start(tmp_path, index):
    rc, out, _, _ = run_plan(tmp_path, index, """\
        launch:
          - node: {pkg: fake, exec: talker, output: screen}
          - node: {pkg: fake, exec: broken}
        """)
    assert rc == 1 and 'cannot start broken' in out and 'stopped talker' in out, out


# ------------------------------------------------------------------------------------------------ CLI
SHIPPED = [('sim_demo.launch.yaml', []),
           ('record.launch.yaml', ['bag:=/tmp/nerfdyn_test_bag', 'duration:=3']),
           ('real_cell.launch.yaml', ['calibration:=/tmp/cell_calibration.yaml'])]


@pytest.mark.parametrize('file,args', SHIPPED, ids=[f for f, _ in SHIPPED])
def test_print_resolves_the_shipped_launch_files(capsys, file, args):
    assert main(['nerfdyn_bringup', file, *args, '--print']) == 0
    out, err = capsys.readouterr()
    exes = {'sim_demo.launch.yaml': ['sim_node', 'mask_node', 'model_node', 'planner_node'],
            'record.launch.yaml': ['sim_node', 'record'],
            'real_cell.launch.yaml': ['mask_node', 'model_node', 'planner_node']}[file]
    existing = {'sim_node': 'nerfdyn_sim', 'record': 'nerfdyn_sim', 'mask_node': 'nerfdyn_perception'}
    for exe in exes:
        assert re.search(rf'^# \[{exe}\] ', out, re.M), out
        if exe in existing:   # these exist: their command line starts with the real executable
            assert re.search(rf'^(\S+=\S+ )*{re.escape(executable(existing[exe], exe))} ', out, re.M), out
    # model_node / planner_node are marked while they do not exist, and --print still succeeds
    for pkg, exe in (('nerfdyn_model', 'model_node'), ('nerfdyn_planner', 'planner_node')):
        if exe in exes:
            try:
                executable(pkg, exe)
            except FileNotFoundError:
                assert f"# MISSING: package '{pkg}' has no executable '{exe}'" in out
                assert exe in err
    if file == 'real_cell.launch.yaml':
        assert '-r /cam0/image_raw:=/camera1/color/image_raw' in out
        assert '-r /cam3/camera_info:=/camera4/color/camera_info' in out
        assert 'FASTRTPS_DEFAULT_PROFILES_FILE=' in out and '-p autostart:=false' in out
    if file == 'record.launch.yaml':
        assert 'record --out /tmp/nerfdyn_test_bag --duration 3\n' in out and 'starts after 4 s' in out
    if file == 'sim_demo.launch.yaml':
        assert '-p image_width:=64' in out and '-p "calibration_path:=\'\'"' in out


def test_print_from_the_source_tree_and_argument_overrides(capsys):
    src = Path(__file__).resolve().parents[1] / 'launch' / 'sim_demo.launch.yaml'
    assert main([str(src), 'image_width:=128', 'task:=/tmp/t.yaml', '--print']) == 0
    out = capsys.readouterr().out
    assert '-p image_width:=128' in out and '-p task_path:=/tmp/t.yaml' in out


def test_show_args(capsys):
    assert main(['nerfdyn_bringup', 'record.launch.yaml', '--show-args']) == 0
    out = capsys.readouterr().out
    assert "'bag':" in out and 'none, required' in out and "(default: '0')" in out


@pytest.mark.parametrize('argv,expected', [
    (['no_such_pkg', 'x.launch.yaml'], "package 'no_such_pkg' not found"),
    (['nerfdyn_bringup', 'nope.launch.yaml'], 'available: ' ),
    (['nerfdyn_bringup', 'record.launch.yaml'], "missing required launch argument 'bag'"),
    (['nerfdyn_bringup', 'record.launch.yaml', 'bag'], "launch arguments are name:=value, got 'bag'"),
    (['nerfdyn_bringup'], "'nerfdyn_bringup' is neither a launch file nor followed by a launch file name"),
    (['a:=b'], 'expected a package or a launch file'),
    (['/no/such/file.launch.yaml'], 'launch file /no/such/file.launch.yaml does not exist'),
])
def test_cli_errors_exit_2_with_a_message(capsys, argv, expected):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith('launch: error: ') and expected in err, err


def test_a_missing_executable_starts_nothing(tmp_path, capsys):
    path = tmp_path / 'missing.launch.yaml'
    path.write_text('launch:\n  - node: {pkg: nerfdyn_sim, exec: sim_node_that_does_not_exist}\n'
                    '  - node: {pkg: nerfdyn_sim, exec: bag_info, args: --help}\n')
    assert main([str(path)]) == 2
    captured = capsys.readouterr()
    assert 'nothing started' in captured.err and 'sim_node_that_does_not_exist' in captured.err
    assert 'started' not in captured.out


def test_console_script_help():
    proc = subprocess.run([executable('nerfdyn_bringup', 'launch'), '--help'], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith('usage: launch'), proc.stderr
