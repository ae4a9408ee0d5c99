"""``demo``: the planning demo as a ROS 2 graph (the main job, ``make demo``).

    demo [--task FILE] [--timeout S] [--out DIR] [--image-size N] [--camera cam0] [--fps F]
         [--domain-id D] [--discovery-range RANGE] [name:=value ...]

Starts ``sim_node``, ``mask_node``, ``model_node`` and ``planner_node`` as separate processes with the
pip launcher (``launch nerfdyn_bringup sim_demo.launch.yaml``, in its own process group, its output in
``<out>/launch.log`` and one log per node in ``<out>/logs/``) on the box-sorting task (default: the
planner's packaged ``two_box_sorting.yaml``, which sim_node builds as its scene and planner_node plans).
A monitor node in this process watches the graph, shows one progress line (elapsed time, pushes,
planner state, goal objects inside their regions) and records frames: the chosen camera's image with the
goal regions and the planned pusher path projected into it, next to the model's rendering of its belief
(``/nerfdyn/render``). The demo ends when every goal object's ground-truth center has been inside its
region for ``--hold`` seconds, when the planner reports done, when the planner gave up, or on timeout;
the launcher is then stopped with SIGINT (it stops the nodes). Ground truth (``/sim/object_poses``,
``/sim/scene``) is read here for the success check only; it never feeds the planner.

Writes into ``--out`` (default ``reports/demo/<YYYYmmdd-HHMMSS>``): ``report.json``, ``demo.gif``,
``final.png``, ``launch.log``, ``logs/`` (per node) and ``ros_home/`` (the graph's ROS_HOME: calibration,
ROS logs). Extra ``name:=value`` arguments go to the launch file (e.g. ``seed:=3``,
``params_file:=my.yaml``).

Exit status: 0 solved, 1 not solved (timeout, planner gave up, a node died, Ctrl-C), 2 start-up error
(bad arguments, the graph did not come up).

Modules: ``demo_args`` (the command line), ``demo_processes`` (domain id, environment, launcher, leftover
nodes), ``demo_monitor`` (the rclpy node watching the graph), ``demo_rules`` (ground truth, counting, when
the demo ends: on the planner's typed status, ``nerfdyn_common.status``), ``demo_frames`` (drawing, GIF,
PNG), ``demo_report`` (report.json, summary); this one runs them (``Demo``) and shows the progress line.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nerfdyn_bringup.demo_args import parse_args
from nerfdyn_bringup.demo_frames import (
    FrameRecorder,
    annotate_camera,
    compose_frame,
    resize_to_height,
    save_png,
    short_state,
    status_text,
)
from nerfdyn_bringup.demo_monitor import Monitor
from nerfdyn_bringup.demo_processes import choose_domain_id, graph_env, kill_leftover_nodes, launch_command
from nerfdyn_bringup.demo_report import build_report, machine_info, summary_lines
from nerfdyn_bringup.demo_rules import (
    EXIT_FAILED,
    EXIT_STARTUP,
    SIM_CAMERAS,
    Outcome,
    SuccessTracker,
    counted_topics,
    end_decision,
)
from nerfdyn_common.calibration import Calibration, CalibrationError, PinholeCamera, load_calibration
from nerfdyn_common.status import EndReason
from nerfdyn_common.status import PlannerKey as K
from nerfdyn_planner.tasks import Task, TaskError, load_task


# ================================================================================================ progress
class Progress:
    """One refreshed status line on a terminal (a plain line every ``period`` s otherwise); events above it."""

    def __init__(self, stream=None, period: float = 15.0):
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.period = period
        self._last_plain = -math.inf
        self._shown = False

    def line(self, t: float, text: str) -> None:
        if self.tty:
            width = max(20, _terminal_width() - 1)
            self.stream.write('\r\x1b[K' + text[:width])
            self._shown = True
        elif t - self._last_plain >= self.period:
            self.stream.write(text + '\n')
            self._last_plain = t
        self.stream.flush()

    def say(self, text: str) -> None:
        if self.tty and self._shown:
            self.stream.write('\r\x1b[K')
            self._shown = False
        self.stream.write(text + '\n')
        self.stream.flush()

    def done(self) -> None:
        if self.tty and self._shown:
            self.stream.write('\n')
            self._shown = False
        self.stream.flush()


def _terminal_width() -> int:
    try:
        return os.get_terminal_size().columns
    except OSError:
        return 120


# ================================================================================================ the demo
@dataclass
class _Signals:
    interrupted: bool = False
    count: int = 0
    hurry: Any = None

    def handler(self, signum, _frame) -> None:
        self.count += 1
        self.interrupted = True
        if self.count > 1 and self.hurry is not None:
            self.hurry.set()


@dataclass
class Demo:
    args: argparse.Namespace
    argv: list[str]
    out: Path = field(init=False)

    def __post_init__(self) -> None:
        self.out = self.args.out
        self.progress = Progress()
        self.t0 = time.monotonic()
        self.task: Task | None = None
        self.launch_cmd: list[str] = []
        self.launcher: subprocess.Popen | None = None
        self.launcher_rc: int | None = None
        self.monitor: Monitor | None = None
        self.calibration: Calibration | None = None
        self.camera: PinholeCamera | None = None
        self.tracker: SuccessTracker | None = None
        self.recorder = FrameRecorder(self.args.fps, self.args.max_frames)
        self.last_frame: np.ndarray | None = None
        self.domain_id: int | None = None
        self.discovery = ''
        self._log_pos = 0
        self._events_shown = 0
        self._state_key: tuple | None = None
        self._state_since = 0.0

    def elapsed(self) -> float:
        return time.monotonic() - self.t0

    # ---------------------------------------------------------------- main
    def run(self) -> int:
        import threading

        sig = _Signals(hurry=threading.Event())
        previous = {s: signal.signal(s, sig.handler) for s in (signal.SIGINT, signal.SIGTERM)}
        outcome: Outcome | None = None
        try:
            outcome = self._start()
            if outcome is None:
                outcome = self._loop(sig)
        except Exception as exc:   # still stop the graph and write the report
            outcome = Outcome(False, f'demo error: {type(exc).__name__}: {exc}', EXIT_FAILED)
            raise
        finally:
            self.progress.done()
            if self.launcher is not None:
                self._stop_graph(sig)
            try:
                if outcome is not None:
                    self._finish(outcome)
            finally:
                if self.monitor is not None:
                    self.monitor.close()
                for s, h in previous.items():
                    signal.signal(s, h)
        return outcome.exit_code

    def _start(self) -> Outcome | None:
        a = self.args
        if (self.out / 'report.json').exists():
            print(f'demo: {self.out} already holds a report.json; choose another --out', file=sys.stderr)
            raise SystemExit(EXIT_STARTUP)
        self.out.mkdir(parents=True, exist_ok=True)
        try:
            self.task = load_task(a.task)
        except TaskError as exc:
            return Outcome(False, f'bad task: {exc}', EXIT_STARTUP)
        if self.task.initial is None:
            return Outcome(False, f'task {a.task} has no initial scene for sim_node', EXIT_STARTUP)
        self.tracker = SuccessTracker(self.task)
        from nerfdyn_common.processes import executable, start_in_group

        try:
            launcher = executable('nerfdyn_bringup', 'launch')
        except (FileNotFoundError, LookupError, ValueError) as exc:
            return Outcome(False, f'no launcher: {exc}', EXIT_STARTUP)
        self.domain_id = choose_domain_id(os.environ, a.domain_id)
        self.discovery = a.discovery_range or os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') or 'LOCALHOST'
        ros_home = self.out / 'ros_home'
        ros_home.mkdir(exist_ok=True)
        env = graph_env(os.environ, self.domain_id, self.discovery, ros_home)
        for key in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_HOME'):
            os.environ[key] = env[key]     # the monitor joins the same graph
        self.launch_cmd = launch_command(launcher, a, self.out / 'logs')
        self.progress.say(f'demo: task {self.task.name or a.task} ({", ".join(self.task.goals)}), camera images '
                          f'{a.image_size}x{a.image_size} at {a.rate:g} Hz, ROS_DOMAIN_ID={self.domain_id}, '
                          f'discovery {self.discovery}, timeout {a.timeout:g} s')
        self.progress.say(f'demo: report folder {self.out}')
        self.progress.say(f'demo: starting the graph: {shlex.join(self.launch_cmd)}')
        with open(self.out / 'launch.log', 'wb') as log:
            self.launcher = start_in_group(self.launch_cmd, env=env, stdin=subprocess.DEVNULL, stdout=log,
                                           stderr=subprocess.STDOUT, cwd=self.out)
        self.monitor = Monitor(self.domain_id, a.camera, self.elapsed)
        return None

    def _loop(self, sig: _Signals) -> Outcome:
        a, m = self.args, self.monitor
        last_progress = -math.inf
        while True:
            m.spin_once(0.05)
            t = self.elapsed()
            if self.launcher_rc is None:
                self.launcher_rc = self.launcher.poll()
            self._relay_launcher_log()
            self._show_events()
            if self.calibration is None:
                problem = self._try_calibration()
                if problem:
                    return Outcome(False, problem, EXIT_STARTUP)
            centers = m.ground_truth()
            if centers is not None:
                self.tracker.update(t, centers)
            state = m.planner_values.get(K.STATE)
            end = m.planner_values.get(K.END_REASON, EndReason.NONE)
            if (state, end) != self._state_key:
                self._state_key, self._state_since = (state, end), t
            if self.recorder.due(t):
                frame = self._frame(t)
                if frame is not None:
                    self.recorder.add(t, frame)
                    self.last_frame = frame
            if t - last_progress >= 0.5:
                last_progress = t
                self.progress.line(t, self._status(t))
            outcome = end_decision(
                elapsed=t, timeout=a.timeout, startup_timeout=a.startup_timeout, hold_s=a.hold,
                solved_for=self.tracker.held_for(t), solved_now=self.tracker.solved,
                planner_ready=m.planner_seen_at is not None, planner_state=state, planner_end=end,
                planner_state_for=t - self._state_since, launcher_rc=self.launcher_rc, interrupted=sig.interrupted)
            if outcome is not None:
                self.progress.done()
                return outcome

    def _try_calibration(self) -> str | None:
        path = self.out / 'ros_home' / 'nerfdyn' / 'calibration.yaml'
        if not path.exists():
            return None
        try:
            self.calibration = load_calibration(path)
            self.camera = self.calibration.camera(self.args.camera)
        except CalibrationError as exc:
            self.calibration = None
            return f'bad calibration: {exc}'
        except KeyError as exc:
            return f'--camera: {exc.args[0]}'
        self.monitor.event(f'calibration {path}: cameras {", ".join(self.calibration.names)}')
        return None

    def _status(self, t: float) -> str:
        m = self.monitor
        v = m.planner_values
        inside = self.tracker.inside_count if self.tracker else None
        return status_text(t, m.pushes, short_state(v.get(K.STATE), v.get(K.REASON, '')), inside,
                           len(self.task.goals))

    def _frame(self, t: float) -> np.ndarray | None:
        m = self.monitor
        img = m.camera_image()
        if img is None:
            return None
        h = self.args.frame_height
        panel = resize_to_height(img, h)
        if self.camera is not None and (self.camera.width, self.camera.height) == (img.shape[1], img.shape[0]):
            annotate_camera(panel, self.camera, self.task, m.plan, m.centers_with_names())
        v = m.planner_values
        inside = self.tracker.inside_count if self.tracker else None
        caption = status_text(t, m.pushes, short_state(v.get(K.STATE), v.get(K.REASON, ''), 40), inside,
                              len(self.task.goals))
        return compose_frame(panel, m.render_image(), caption, h,
                             camera_title=f'{self.args.camera}: goal regions, planned path, model centers')

    def _relay_launcher_log(self) -> None:
        """Show the launcher's own lines ('[launch] started/died/stopped ...') as events."""
        path = self.out / 'launch.log'
        try:
            with open(path, 'rb') as f:
                f.seek(self._log_pos)
                chunk = f.read()
        except OSError:
            return
        end = chunk.rfind(b'\n')
        if end < 0:
            return
        self._log_pos += end + 1
        for line in chunk[:end].decode(errors='replace').splitlines():
            if line.startswith('[launch]') or 'Traceback' in line or ': error' in line:
                self.monitor.event(line)

    def _show_events(self) -> None:
        events = self.monitor.events
        while self._events_shown < len(events):
            self.progress.say(events[self._events_shown])
            self._events_shown += 1

    # ---------------------------------------------------------------- stopping
    def _stop_graph(self, sig: _Signals) -> None:
        from nerfdyn_common.processes import stop_groups

        if self.launcher.poll() is None:
            self.progress.say(f'demo: stopping the graph (SIGINT to the launcher, pid {self.launcher.pid})')
            sig.hurry.clear()
            outcome = stop_groups([self.launcher], [(signal.SIGINT, 30.0), (signal.SIGTERM, 15.0)], kill_wait=5.0,
                                  kill_leftovers=True, hurry=sig.hurry)[0]
            if outcome.killed:
                self.progress.say('demo: the launcher had to be SIGKILLed')
        self.launcher_rc = self.launcher.poll() if self.launcher_rc is None else self.launcher_rc
        if self.monitor is not None:
            self._relay_launcher_log()
            self._show_events()
        kill_leftover_nodes(self.out / 'launch.log', self.progress.say)

    # ---------------------------------------------------------------- report
    def _finish(self, outcome: Outcome) -> None:
        m, a = self.monitor, self.args
        t = self.elapsed()
        files = {'report': 'report.json', 'launch_log': 'launch.log', 'node_logs': 'logs/', 'ros_home': 'ros_home/'}
        if m is not None:
            frame = self._frame(t) if m.image_raw is not None else None
            if frame is None:
                frame = self.last_frame
            if frame is not None:
                save_png(self.out / 'final.png', frame)
                files['final_frame'] = 'final.png'
                n = self.recorder.write_gif(self.out / 'demo.gif', a.gif_frame_ms, frame)
                files['gif'] = f'demo.gif ({n} frames)'
        final = m.ground_truth() if m is not None else None
        tracker = self.tracker
        report = build_report(
            outcome=outcome, task=self.task, task_path=a.task, elapsed=t,
            solved_at=tracker.since if tracker else None,
            first_push_at=m.first_push_at if m else None, planner_ready_at=m.planner_seen_at if m else None,
            pushes=m.pushes if m else 0, planner_values=m.planner_values if m else {},
            planning_s=m.planning_s if m else [],
            topics=m.counter.summary(counted_topics([*SIM_CAMERAS, a.camera])) if m else {},
            diagnostics=m.diag_counter.summary() if m else {},
            final_centers=final or {}, initial_centers=m.initial_ground_truth() if m else {},
            command=self.argv, launch_cmd=self.launch_cmd, launcher_rc=self.launcher_rc,
            options={'task': str(a.task), 'timeout': a.timeout, 'startup_timeout': a.startup_timeout,
                     'image_size': a.image_size, 'rate_hz': a.rate, 'camera': a.camera, 'fps': a.fps,
                     'hold_s': a.hold, 'domain_id': self.domain_id, 'discovery_range': self.discovery,
                     'launch_args': list(a.launch_args)},
            files=files, machine=machine_info())
        path = self.out / 'report.json'
        path.write_text(json.dumps(report, indent=2) + '\n')
        for line in summary_lines(report):
            print(line)
        print(f'demo: report {path}')


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    return Demo(args, ['demo', *argv]).run()


if __name__ == '__main__':
    sys.exit(main())
