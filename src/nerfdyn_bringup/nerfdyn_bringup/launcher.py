"""``launch``: run a ROS 2 YAML launch file where there is no ``ros2 launch`` (the pip ROS wheels).

    launch <package> <file.launch.yaml> [name:=value ...]
    launch path/to/file.launch.yaml [name:=value ...]

The file is resolved by ``launch_file`` (the subset of the YAML frontend nerfdyn uses); each ``node``
runs in its own process group (``nerfdyn_common.processes.start_in_group``) with its output prefixed
``[label] ``. Ctrl-C or SIGTERM stops everything as ``ros2 launch`` does: SIGINT to every group, SIGTERM
after ``--sigterm-timeout``, SIGKILL after ``--sigkill-timeout`` more; a second Ctrl-C skips the wait.
A process that exits with a non-zero code stops the others (``--no-exit-on-failure`` keeps them), so
does one marked ``on_exit: shutdown`` whatever its code.

Exit status: 0 when everything ended cleanly (by itself with code 0, or stopped by SIGINT/SIGTERM);
1 when a process failed or had to be SIGKILLed; 2 when nothing was started (bad file, argument,
package or executable).
"""

from __future__ import annotations

import argparse
import datetime
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TextIO

from nerfdyn_bringup.launch_file import (
    LaunchError,
    LaunchPlan,
    ProcessSpec,
    declared_arguments,
    find_launch_file,
    format_plan,
    parse_cli_arguments,
    resolve,
)
from nerfdyn_common.processes import kill_group_leftovers, start_in_group, stop_groups

POLL_S = 0.05


def _signal_name(sig: int) -> str:
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f'signal {sig}'


def describe_exit(returncode: int) -> str:
    """'exit code 2' or 'killed by SIGSEGV' (Popen reports death by a signal as a negative code)."""
    return f'killed by {_signal_name(-returncode)}' if returncode < 0 else f'exit code {returncode}'


def default_log_dir() -> Path:
    """``$ROS_LOG_DIR``, else ``$ROS_HOME/log``, else ``~/.ros/log`` (where ``ros2 launch`` logs), one dir per run."""
    base = os.environ.get('ROS_LOG_DIR') or (
        str(Path(os.environ['ROS_HOME']) / 'log') if os.environ.get('ROS_HOME') else str(Path.home() / '.ros' / 'log'))
    stamp = datetime.datetime.now().strftime('%Y-%m-%d-%H-%M-%S')
    return Path(base) / f'nerfdyn_launch_{stamp}_{os.getpid()}'


@dataclass
class _Running:
    spec: ProcessSpec
    popen: subprocess.Popen
    log: IO[bytes] | None
    threads: list[threading.Thread] = field(default_factory=list)
    done: bool = False


class Supervisor:
    """Starts a plan's processes, relays their output and stops them all (see the module docstring)."""

    def __init__(self, plan: LaunchPlan, *, exit_on_failure: bool = True, sigterm_timeout: float = 5.0,
                 sigkill_timeout: float = 5.0, log_dir: Path | None = None, out: TextIO | None = None):
        self.plan = plan
        self.exit_on_failure = exit_on_failure
        self.escalation = ((signal.SIGINT, sigterm_timeout), (signal.SIGTERM, sigkill_timeout))
        self.kill_wait = 5.0
        self.log_dir = log_dir
        self.out = out or sys.stdout
        self.running: list[_Running] = []
        self.failures: list[str] = []
        self._lock = threading.Lock()
        self._stop_reason: str | None = None
        self._hurry = threading.Event()
        self._screen_ok = True

    # ------------------------------------------------------------------ output
    def say(self, msg: str) -> None:
        self._write(f'[launch] {msg}\n')

    def _write(self, text: str) -> None:
        with self._lock:
            if not self._screen_ok:
                return
            try:
                self.out.write(text)
                self.out.flush()
            except (BrokenPipeError, ValueError):   # our stdout went away: keep supervising silently
                self._screen_ok = False

    def _pump(self, stream: IO[bytes], label: str, to_screen: bool, log: IO[bytes] | None) -> None:
        for raw in iter(stream.readline, b''):
            if log is not None:
                with self._lock:
                    log.write(raw)
            if to_screen:
                self._write(f'[{label}] {raw.decode(errors="replace").rstrip()}\n')
        stream.close()

    # ---------------------------------------------------------------- lifecycle
    def request_stop(self, reason: str) -> None:
        if self._stop_reason is None:
            self._stop_reason = reason

    def _on_signal(self, signum: int, _frame) -> None:
        if self._stop_reason is not None:   # a second Ctrl-C while stopping: don't wait out the current step
            self._hurry.set()
        self.request_stop(f'received {_signal_name(signum)}')

    def _start(self, spec: ProcessSpec) -> bool:
        env = dict(os.environ)
        # Line-by-line output through our pipes, as `ros2 launch` gets it.
        env.setdefault('PYTHONUNBUFFERED', '1')
        env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
        env.update(spec.env)
        log = None
        if self.log_dir is not None:
            log = open(self.log_dir / f'{spec.label}.log', 'wb')  # noqa: SIM115 - closed in run()
        try:
            popen = start_in_group(spec.cmd, env=env, cwd=spec.cwd, stdin=subprocess.DEVNULL,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        except OSError as exc:
            if log is not None:
                log.close()
            self.say(f'cannot start {spec.label} ({spec.cmd[0]}): {exc.strerror or exc}')
            self.failures.append(spec.label)
            return False
        run = _Running(spec, popen, log)
        self.say(f'started {spec.label} (pid {popen.pid}): {spec.package or "-"}/{spec.executable}')
        for stream, to_screen in ((popen.stdout, spec.output != 'log'), (popen.stderr, True)):
            t = threading.Thread(target=self._pump, args=(stream, spec.label, to_screen, log), daemon=True)
            t.start()
            run.threads.append(t)
        self.running.append(run)
        return True

    def _check_exits(self) -> None:
        for run in self.running:
            if run.done or run.popen.poll() is None:
                continue
            run.done = True
            rc = run.popen.returncode
            if kill_group_leftovers(run.popen):
                self.say(f'{run.spec.label}: killed processes it left behind in its group')
            if rc != 0:
                self.failures.append(run.spec.label)
                self.say(f'{run.spec.label} (pid {run.popen.pid}) died: {describe_exit(rc)}')
                if self.exit_on_failure:
                    self.request_stop(f'{run.spec.label} failed; stopping the others (--no-exit-on-failure '
                                      'keeps them running)')
            else:
                self.say(f'{run.spec.label} (pid {run.popen.pid}) exited: exit code 0')
            if run.spec.on_exit_shutdown:
                self.request_stop(f'{run.spec.label} exited and has on_exit: shutdown')

    def run(self) -> int:
        """Start, supervise, stop; returns the exit status (0 clean, 1 a failure or a SIGKILL)."""
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.say(f'logs in {self.log_dir}')
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            t0 = time.monotonic()
            waiting = sorted(self.plan.processes, key=lambda p: p.delay)   # stable: file order within a delay
            while True:
                while waiting and self._stop_reason is None and time.monotonic() - t0 >= waiting[0].delay:
                    if not self._start(waiting.pop(0)) and self.exit_on_failure:
                        self.request_stop('a process could not be started')
                self._check_exits()
                if self._stop_reason is not None:
                    break
                if not waiting and all(r.done for r in self.running):
                    self.say('all processes have exited')
                    break
                time.sleep(POLL_S)
            killed = self._stop_all()
        finally:
            for run in self.running:
                for t in run.threads:
                    t.join(timeout=2.0)
                if run.log is not None:
                    run.log.close()
            # only now: a Ctrl-C while the output threads drain must not end in a KeyboardInterrupt traceback
            for s, handler in previous.items():
                signal.signal(s, handler)
        if self.failures:
            self.say(f'failed: {", ".join(self.failures)}')
        return 1 if self.failures or killed else 0

    def _stop_all(self) -> bool:
        """Stop whatever still runs; True if something needed SIGKILL."""
        self._check_exits()   # report exits that happened since the last poll before stopping the rest
        alive = [r for r in self.running if not r.done]
        if not alive:
            return False
        self.say(f'{self._stop_reason}: stopping {", ".join(r.spec.label for r in alive)} (SIGINT)')

        def escalate(sig: int, popens: list[subprocess.Popen]) -> None:
            names = [r.spec.label for r in alive if r.popen in popens]
            self.say(f'still running: {", ".join(names)}; sending {_signal_name(sig)}')

        outcomes = stop_groups([r.popen for r in alive], self.escalation, kill_wait=self.kill_wait,
                               kill_leftovers=True, hurry=self._hurry, on_escalate=escalate)
        killed = False
        for run, outcome in zip(alive, outcomes, strict=True):
            run.done = True
            if outcome.returncode is None:
                self.say(f'{run.spec.label} (pid {run.popen.pid}) survived SIGKILL')
            else:
                how = ' after SIGKILL' if outcome.killed and outcome.returncode != -signal.SIGKILL else ''
                self.say(f'stopped {run.spec.label}: {describe_exit(outcome.returncode)}{how}')
            if outcome.leftovers_killed:
                self.say(f'{run.spec.label}: killed processes it left behind in its group')
            killed |= outcome.killed or outcome.returncode is None
        return killed


# ------------------------------------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='launch', formatter_class=argparse.RawDescriptionHelpFormatter,
        usage='launch [options] (PACKAGE FILE.launch.yaml | PATH.launch.yaml) [name:=value ...]',
        description='Run a ROS 2 YAML launch file without ros2 launch (the subset nerfdyn uses: arg, let, node, '
                    'include, group, push-ros-namespace, set_env, timer; $(var), $(env), $(optenv), '
                    '$(find-pkg-share), $(find-pkg-prefix), $(dirname), $(filename)).',
        epilog='examples:\n'
               '  launch nerfdyn_bringup sim_demo.launch.yaml image_width:=128 image_height:=128\n'
               '  launch nerfdyn_bringup record.launch.yaml bag:=runs/rec0 duration:=10\n'
               '  launch src/nerfdyn_bringup/launch/sim_demo.launch.yaml --print\n\n'
               'exit status: 0 clean, 1 a process failed or needed SIGKILL, 2 nothing started (bad file, '
               'argument, package or executable)')
    p.add_argument('target', nargs='+', metavar='TARGET',
                   help='a package and the name of a launch file in it, or a path; then name:=value launch '
                        'arguments')
    p.add_argument('-p', '--print', action='store_true',
                   help='print the resolved command lines and start nothing (a missing executable is marked, '
                        'not an error)')
    p.add_argument('-s', '--show-args', action='store_true', help="show the file's launch arguments and exit")
    p.add_argument('--exit-on-failure', action=argparse.BooleanOptionalAction, default=True,
                   help='stop every process when one exits with a non-zero code (default: on)')
    p.add_argument('--sigterm-timeout', type=float, default=5.0, metavar='S',
                   help='seconds between SIGINT and SIGTERM when stopping (default 5)')
    p.add_argument('--sigkill-timeout', type=float, default=5.0, metavar='S',
                   help='seconds between SIGTERM and SIGKILL when stopping (default 5)')
    p.add_argument('--log-dir', type=Path, metavar='DIR',
                   help="one log file per process (default: $ROS_LOG_DIR or $ROS_HOME/log or ~/.ros/log, "
                        "subdirectory nerfdyn_launch_<time>_<pid>)")
    return p


def split_target(items: list[str]) -> tuple[Path, list[str]]:
    """``[package, file, args...]`` or ``[path, args...]`` -> the launch file and the ``name:=value`` items."""
    first, rest = items[0], items[1:]
    if os.path.isfile(first) or '/' in first or first.endswith('.launch.yaml'):
        if not os.path.isfile(first):
            raise LaunchError(f'launch file {first} does not exist')
        return Path(first), rest
    if ':=' in first:
        raise LaunchError(f'expected a package or a launch file before the arguments, got {first!r}')
    if not rest or ':=' in rest[0]:
        raise LaunchError(f"'{first}' is neither a launch file nor followed by a launch file name "
                          f'(launch <package> <file.launch.yaml> or launch <path>)')
    return find_launch_file(first, rest[0]), rest[1:]


def _show_args(path: Path) -> str:
    decls = declared_arguments(path)
    if not decls:
        return f'{path}: no launch arguments\n'
    lines = ["Arguments (pass arguments as '<name>:=<value>'):", '']
    for d in decls:
        lines.append(f"    '{d.name}':")
        lines.append(f'        {d.description or "no description given"}')
        lines.append('        (default: ' + (repr(d.default) if d.default is not None else 'none, required') + ')')
        lines.append('')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        path, items = split_target(args.target)
        if args.show_args:
            sys.stdout.write(_show_args(path))
            return 0
        plan = resolve(path, parse_cli_arguments(items))
    except LaunchError as exc:
        print(f'launch: error: {exc}', file=sys.stderr)
        return 2
    if args.print:
        sys.stdout.write(format_plan(plan))
        if plan.problems:
            print(f'launch: {len(plan.problems)} process(es) could not start yet: ' + '; '.join(plan.problems),
                  file=sys.stderr)
        return 0
    for w in plan.warnings:
        print(f'launch: warning: {w}', file=sys.stderr)
    if plan.problems:
        print('launch: error: nothing started:\n' + '\n'.join(f'  {p}' for p in plan.problems), file=sys.stderr)
        return 2
    if not plan.processes:
        print(f'launch: {path} starts no process', file=sys.stderr)
        return 0
    log_dir = args.log_dir or default_log_dir()
    return Supervisor(plan, exit_on_failure=args.exit_on_failure, sigterm_timeout=args.sigterm_timeout,
                      sigkill_timeout=args.sigkill_timeout, log_dir=log_dir).run()


if __name__ == '__main__':
    sys.exit(main())
