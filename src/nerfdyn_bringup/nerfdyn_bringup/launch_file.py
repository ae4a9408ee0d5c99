"""ROS 2 YAML launch files -> command lines, without ``launch``/``launch_ros`` (pure: no processes, no rclpy).

The pip ROS wheels have no ``ros2 launch``; this module reads the same ``*.launch.yaml`` files and turns
them into a ``LaunchPlan``: one ``ProcessSpec`` (command line, environment, output mode) per ``node``.
``launcher.py`` runs the plan. Supported, spelled as Jazzy's YAML frontend spells it:

- ``arg`` (name, default, description, choice), ``let`` (name, value)
- ``node`` (pkg, exec, name, namespace, exec_name, output, args, ros_args, cwd, on_exit: shutdown,
  param: name/value pairs and ``from`` a params file, remap: from/to, env: name/value)
- ``include`` (file, arg: name/value), ``group`` (scoped, children), ``push-ros-namespace`` /
  ``push_ros_namespace`` (namespace), ``set_env`` (name, value), ``timer`` (period, children)
- ``if`` / ``unless`` on every tag
- substitutions ``$(var x)``, ``$(env X [default])``, ``$(optenv X [default])``, ``$(find-pkg-share p)``,
  ``$(find-pkg-prefix p)``, ``$(dirname)``, ``$(filename)``, nested and quoted as in the frontend grammar.

Anything else is an error that names the file and the tag, so that a file which resolves here is one
``ros2 launch`` accepts too (the type rules are the YAML frontend's: ``arg`` defaults, ``let`` and
include values are strings, so quote numbers: ``default: '64'``; this parser is laxer only about
repeated spaces between substitution arguments).

Differences from ``ros2 launch`` (deliberate, documented in the README): a ``node`` gets ``--ros-args``
only when it has ROS arguments; ``param`` name/value pairs become ``-p name:=value`` (launch_ros writes
them to a temporary ``/**`` params file: same precedence, later wins); parameter values are typed by
YAML like launch_ros does (``'64'`` -> 64, ``'true'`` -> true).
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import yaml

from nerfdyn_bringup.launch_template import LaunchError, Part, Sub, Text, parse_template, split_command_line

SUPPORTED_TAGS = ('arg', 'let', 'node', 'include', 'group', 'push-ros-namespace', 'push_ros_namespace',
                  'set_env', 'timer')
# Real frontend tags this launcher does not implement: named as such instead of "unknown tag".
KNOWN_UNSUPPORTED_TAGS = frozenset({
    'executable', 'set_parameter', 'set_parameters_from_file', 'set_remap', 'log', 'node_container',
    'composable_node_container', 'load_composable_node', 'lifecycle_node', 'unset_env', 'append_env',
    'set_ros_log_dir', 'set_use_sim_time', 'for', 'for_each', 'reset', 'push_env', 'pop_env', 'shutdown',
    'register_event_handler', 'set_launch_configuration', 'declare_launch_argument'})
_CONDITION = ('if', 'unless')
ATTRIBUTES: dict[str, frozenset[str]] = {
    'arg': frozenset({'name', 'default', 'description', 'choice', *_CONDITION}),
    'let': frozenset({'name', 'value', *_CONDITION}),
    'node': frozenset({'pkg', 'exec', 'name', 'namespace', 'exec_name', 'output', 'args', 'ros_args', 'cwd',
                       'on_exit', 'param', 'remap', 'env', *_CONDITION}),
    'include': frozenset({'file', 'arg', *_CONDITION}),
    'group': frozenset({'scoped', 'children', *_CONDITION}),
    'push-ros-namespace': frozenset({'namespace', *_CONDITION}),
    'push_ros_namespace': frozenset({'namespace', *_CONDITION}),
    'set_env': frozenset({'name', 'value', *_CONDITION}),
    'timer': frozenset({'period', 'children', *_CONDITION}),
}
KNOWN_UNSUPPORTED_ATTRIBUTES: dict[str, frozenset[str]] = {
    'node': frozenset({'respawn', 'respawn_delay', 'respawn_max_retries', 'launch-prefix', 'shell',
                       'emulate_tty', 'sigterm_timeout', 'sigkill_timeout', 'node-name', 'output_format'}),
    'group': frozenset({'forwarding', 'keep'}),
    'include': frozenset({'scoped'}),
}
OUTPUT_MODES = ('screen', 'log', 'both')
SUBSTITUTIONS = ('var', 'env', 'optenv', 'find-pkg-share', 'find-pkg-prefix', 'dirname', 'filename')
_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_NAMESPACE = re.compile(r'/|(/[A-Za-z_][A-Za-z0-9_]*)+')
_ARG_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_.-]*')


# ------------------------------------------------------------------------------------------- packages
class PackageIndex(Protocol):
    """Where packages are installed (``ament_index_python`` in real use, a dict in tests)."""

    def prefix(self, package: str) -> Path:
        """Install prefix of ``package``; raises ``LookupError`` for an unknown package."""
        ...

    def share(self, package: str) -> Path:
        """Share directory of ``package``; raises ``LookupError`` for an unknown package."""
        ...


class AmentIndex:
    """The ament resource index of ``AMENT_PREFIX_PATH`` (what ``ros2 run`` / ``ros2 launch`` use)."""

    def prefix(self, package: str) -> Path:
        from ament_index_python.packages import get_package_prefix
        try:
            return Path(get_package_prefix(package))
        except (KeyError, ValueError) as exc:   # PackageNotFoundError is a KeyError
            raise LookupError(package) from exc

    def share(self, package: str) -> Path:
        from ament_index_python.packages import get_package_share_directory
        try:
            return Path(get_package_share_directory(package, print_warning=False))
        except (KeyError, ValueError) as exc:
            raise LookupError(package) from exc


@dataclass
class StaticIndex:
    """A fixed package -> prefix table (tests, or resolving against a workspace that is not sourced)."""

    prefixes: dict[str, Path]

    def prefix(self, package: str) -> Path:
        if package not in self.prefixes:
            raise LookupError(package)
        return Path(self.prefixes[package])

    def share(self, package: str) -> Path:
        return self.prefix(package) / 'share' / package


def executable_path(index: PackageIndex, package: str, executable: str) -> Path:
    """Where ``ros2 run package executable`` looks: ``<prefix>/lib/<package>/<executable>`` (may not exist)."""
    return index.prefix(package) / 'lib' / package / executable


# ---------------------------------------------------------------------------------------- the plan
@dataclass
class ArgDecl:
    """One ``arg`` tag as found (default and description unexpanded)."""

    name: str
    default: str | None
    description: str
    file: str


@dataclass
class ProcessSpec:
    """One process to start: what ``launcher.py`` runs and ``--print`` shows."""

    label: str                    # output prefix, unique in the plan: the node name, else exec_name, else exec
    package: str | None
    executable: str
    cmd: list[str]                # cmd[0] is the executable's path (the expected one when missing)
    env: dict[str, str]           # additions to the launcher's environment (set_env, node env)
    output: str                   # 'screen' | 'log' | 'both' (launch semantics: 'log' shows stderr only)
    on_exit_shutdown: bool        # on_exit: shutdown -> its exit stops the launch
    delay: float                  # seconds after start-up (timer)
    cwd: str | None
    node_name: str | None         # fully qualified, when the file names the node
    source: str                   # "file: tag path", for messages
    problem: str | None = None    # why it cannot start (missing package, executable or params file)


@dataclass
class LaunchPlan:
    """Everything a launch file resolves to."""

    file: str
    processes: list[ProcessSpec]
    arguments: dict[str, str]            # launch configurations after the top-level file ran
    declared: list[ArgDecl]              # every arg tag that was visited, included files too
    warnings: list[str] = field(default_factory=list)

    @property
    def problems(self) -> list[str]:
        return [f'{p.label}: {p.problem}' for p in self.processes if p.problem]


@dataclass
class _Scope:
    configs: dict[str, str]
    env: dict[str, str]
    namespace: str | None

    def copy(self) -> _Scope:
        return _Scope(dict(self.configs), dict(self.env), self.namespace)


@dataclass(frozen=True)
class _Loc:
    file: str
    path: str

    def child(self, index: int, tag: str, hint: str = '') -> _Loc:
        return _Loc(self.file, f'{self.path}[{index}].{tag}{hint}')

    def entry(self, attr: str, index: int) -> _Loc:
        """An entry of a list attribute (param, remap, env, include arg)."""
        return _Loc(self.file, f'{self.path} {attr}[{index}]')

    def error(self, msg: str) -> LaunchError:
        return LaunchError(f'{self.file}: {self.path}: {msg}')


def load_launch_yaml(path: str | Path) -> list[Any]:
    """The entity list under the root ``launch:`` key of a YAML launch file."""
    path = Path(path)
    try:
        tree = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise LaunchError(f'cannot read launch file {path}: {exc.strerror or exc}') from None
    except yaml.YAMLError as exc:
        raise LaunchError(f'{path}: not valid YAML: {exc}') from None
    if not isinstance(tree, dict) or list(tree) != ['launch']:
        got = list(tree) if isinstance(tree, dict) else type(tree).__name__
        raise LaunchError(f"{path}: the root must be a mapping with the single key 'launch' (got {got})")
    entities = tree['launch']
    if entities is None:
        return []
    if not isinstance(entities, list):
        raise LaunchError(f"{path}: 'launch' must be a list of tags (got {type(entities).__name__})")
    return entities


def _tag_of(item: Any, loc: _Loc, index: int) -> tuple[str, Any]:
    if not isinstance(item, dict) or len(item) != 1:
        raise LaunchError(f'{loc.file}: {loc.path}[{index}]: each entry must be a mapping with one key, the tag '
                          f'(got {item!r})')
    tag, body = next(iter(item.items()))
    return str(tag), body


def typed_parameter_value(text: str) -> Any:
    """Type a parameter value as launch_ros does (``coerce_to_type`` with no type): YAML rules, so
    ``'64'`` -> 64, ``'true'`` -> True, ``"'64'"`` -> the string '64'; the empty string stays ''.

    Raises ``ValueError`` for what no ROS parameter can hold (null, mappings, dates, mixed lists): quote
    the value (``value: "'$(var x)'"``) to keep it a string.
    """
    if not text:
        return text
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f'{text!r} is not valid YAML: {exc}') from None
    if isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list) and value and all(isinstance(v, bool | int | float | str) for v in value) \
            and len({type(v) for v in value}) == 1:
        return value
    raise ValueError(f'{text!r} reads as {type(value).__name__} in YAML, which is no parameter type '
                     '(quote it to keep a string)')


def render_parameter_value(value: Any) -> str:
    """The ``-p name:=VALUE`` text that rcl's YAML parser reads back as ``value`` (strings quoted if needed)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 30).strip()
    if text.endswith('\n...'):
        text = text[:-4].rstrip()
    return text


def _truthy(value: str, loc: _Loc, what: str) -> bool:
    v = value.strip().lower()
    if v in ('true', '1'):
        return True
    if v in ('false', '0'):
        return False
    raise loc.error(f"{what} must be 'true' or 'false' (or 1/0), got {value!r}")


class _Resolver:
    def __init__(self, index: PackageIndex, environ: Mapping[str, str], check_files: bool):
        self.index = index
        self.environ = environ
        self.check_files = check_files
        self.processes: list[ProcessSpec] = []
        self.declared: list[ArgDecl] = []
        self.warnings: list[str] = []
        self._include_stack: list[str] = []

    # ------------------------------------------------------------------ values
    def _eval(self, parts: list[Part] | tuple[Part, ...], scope: _Scope, loc: _Loc) -> str:
        return ''.join(p.text if isinstance(p, Text) else self._eval_sub(p, scope, loc) for p in parts)

    def _eval_sub(self, sub: Sub, scope: _Scope, loc: _Loc) -> str:
        args = [self._eval(a, scope, loc) for a in sub.args]

        def arity(lo: int, hi: int) -> None:
            if not lo <= len(args) <= hi:
                want = str(lo) if lo == hi else f'{lo} to {hi}'
                raise loc.error(f'$({sub.name}) takes {want} argument(s), got {len(args)}: {args}')

        if sub.name == 'var':
            arity(1, 1)
            if args[0] not in scope.configs:
                raise loc.error(f"launch argument '{args[0]}' is not set in $(var {args[0]}) "
                                f"(declare it with an 'arg' tag or pass {args[0]}:=VALUE)")
            return scope.configs[args[0]]
        if sub.name in ('env', 'optenv'):
            arity(1, 2)
            value = scope.env.get(args[0], self.environ.get(args[0]))
            if value is not None:
                return value
            if len(args) == 2:
                return args[1]
            if sub.name == 'optenv':
                return ''
            raise loc.error(f"environment variable '{args[0]}' is not set (use $(env {args[0]} DEFAULT) "
                            'or $(optenv ...) for a default)')
        if sub.name in ('find-pkg-share', 'find-pkg-prefix'):
            arity(1, 1)
            try:
                path = self.index.share(args[0]) if sub.name == 'find-pkg-share' else self.index.prefix(args[0])
            except LookupError:
                raise loc.error(f"package '{args[0]}' not found in $({sub.name} {args[0]}) "
                                '(is the workspace built and sourced?)') from None
            return str(path)
        if sub.name in ('dirname', 'filename'):
            arity(0, 0)
            return str(Path(loc.file).parent) if sub.name == 'dirname' else loc.file
        raise loc.error(f'unsupported substitution $({sub.name} ...) (supported: '
                        + ', '.join(f'$({s})' for s in SUBSTITUTIONS) + ')')

    def _template(self, value: Any, scope: _Scope, loc: _Loc, what: str) -> str:
        if not isinstance(value, str):
            hint = ' (YAML reads unquoted yes/no/on/off/true/false as booleans)' if isinstance(value, bool) else ''
            raise loc.error(f"{what} must be a string (quote it: '{value}'), got {type(value).__name__}{hint}")
        try:
            parts = parse_template(value)
        except LaunchError as exc:
            raise loc.error(f'{what}: {exc}') from None
        return self._eval(parts, scope, loc)

    def _attr(self, attrs: dict, name: str, scope: _Scope, loc: _Loc, tag: str,
              required: bool = False) -> str | None:
        if name not in attrs:
            if required:
                raise loc.error(f"{tag} needs the attribute '{name}'")
            return None
        return self._template(attrs[name], scope, loc, f"{tag} attribute '{name}'")

    def _param_value(self, value: Any, scope: _Scope, loc: _Loc, what: str) -> Any:
        if isinstance(value, bool | int | float):
            return value
        if isinstance(value, str):
            try:
                return typed_parameter_value(self._template(value, scope, loc, what))
            except ValueError as exc:
                raise loc.error(f'{what}: {exc}') from None
        if isinstance(value, list) and value:
            items = [self._param_value(v, scope, loc, what) for v in value]
            if len({type(v) for v in items}) != 1 or isinstance(items[0], list):
                raise loc.error(f'{what}: a list parameter must hold values of one scalar type, got {items}')
            return items
        raise loc.error(f'{what} must be a scalar or a non-empty list, got {value!r}')

    # ---------------------------------------------------------------- entities
    def run_file(self, path: Path, scope: _Scope, delay: float) -> None:
        key = str(path.resolve())
        if key in self._include_stack:
            raise LaunchError(f'{path}: included from itself (include loop: '
                              + ' -> '.join([*self._include_stack, key]) + ')')
        self._include_stack.append(key)
        try:
            # absolute, not resolved: $(dirname) of an installed file stays in install/ (os.path.abspath, as launch)
            self.run_entities(load_launch_yaml(path), scope, _Loc(os.path.abspath(path), 'launch'), delay)
        finally:
            self._include_stack.pop()

    def run_entities(self, items: list[Any], scope: _Scope, loc: _Loc, delay: float) -> None:
        for k, item in enumerate(items):
            tag, body = _tag_of(item, loc, k)
            self.run_entity(tag, body, scope, loc.child(k, tag, self._hint(tag, body)), delay)

    @staticmethod
    def _hint(tag: str, body: Any) -> str:
        if isinstance(body, dict):
            for key in ('name', 'exec', 'file', 'namespace'):
                if isinstance(body.get(key), str):
                    return f' ({key}: {body[key]})'
        return ''

    def _check_attributes(self, tag: str, attrs: dict, loc: _Loc) -> None:
        for name in attrs:
            if name in ATTRIBUTES[tag]:
                continue
            if name in KNOWN_UNSUPPORTED_ATTRIBUTES.get(tag, ()):
                raise loc.error(f"attribute '{name}' of {tag} is valid for ros2 launch but not supported by this "
                                f'launcher (supported: {", ".join(sorted(ATTRIBUTES[tag]))})')
            raise loc.error(f"unknown attribute '{name}' of {tag} (supported: {', '.join(sorted(ATTRIBUTES[tag]))})")

    def run_entity(self, tag: str, body: Any, scope: _Scope, loc: _Loc, delay: float) -> None:
        if tag not in SUPPORTED_TAGS:
            if tag in KNOWN_UNSUPPORTED_TAGS:
                raise loc.error(f"tag '{tag}' is valid for ros2 launch but not supported by this launcher "
                                f'(supported: {", ".join(SUPPORTED_TAGS)})')
            raise loc.error(f"unknown tag '{tag}' (supported: {', '.join(SUPPORTED_TAGS)})")
        # group and timer may be a bare list of children
        if tag in ('group', 'timer') and isinstance(body, list):
            body = {'children': body}
        if body is None and tag == 'group':
            body = {}
        if not isinstance(body, dict):
            raise loc.error(f'{tag} must be a mapping of attributes, got {type(body).__name__}')
        self._check_attributes(tag, body, loc)
        if 'if' in body and not _truthy(self._attr(body, 'if', scope, loc, tag), loc, "'if'"):
            return
        if 'unless' in body and _truthy(self._attr(body, 'unless', scope, loc, tag), loc, "'unless'"):
            return
        handler = {'arg': self._arg, 'let': self._let, 'node': self._node, 'include': self._include,
                   'group': self._group, 'push-ros-namespace': self._push_ns, 'push_ros_namespace': self._push_ns,
                   'set_env': self._set_env, 'timer': self._timer}[tag]
        handler(body, scope, loc, delay)

    def _arg(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        name = self._attr(attrs, 'name', scope, loc, 'arg', required=True)
        description = attrs.get('description', '')
        if not isinstance(description, str):
            raise loc.error('arg attribute \'description\' must be a string')
        default_raw = attrs.get('default')
        if default_raw is not None and not isinstance(default_raw, str):
            raise loc.error(f"arg '{name}': default must be a string (quote it: default: '{default_raw}'), "
                            f'got {type(default_raw).__name__}')
        self.declared.append(ArgDecl(name, default_raw, description, loc.file))
        if name not in scope.configs:
            if default_raw is None:
                what = f' ({description})' if description else ''
                raise loc.error(f"missing required launch argument '{name}'{what}: pass {name}:=VALUE")
            scope.configs[name] = self._template(default_raw, scope, loc, f"arg '{name}' default")
        choices = attrs.get('choice')
        if choices is not None:
            if not isinstance(choices, list) or not all(isinstance(c, dict) and list(c) == ['value']
                                                         for c in choices):
                raise loc.error(f"arg '{name}': choice must be a list of {{value: ...}} entries")
            allowed = [str(c['value']) for c in choices]
            if scope.configs[name] not in allowed:
                raise loc.error(f"launch argument '{name}' is {scope.configs[name]!r}, not one of {allowed}")

    def _let(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        name = self._attr(attrs, 'name', scope, loc, 'let', required=True)
        scope.configs[name] = self._attr(attrs, 'value', scope, loc, 'let', required=True)

    def _set_env(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        name = self._attr(attrs, 'name', scope, loc, 'set_env', required=True)
        scope.env[name] = self._attr(attrs, 'value', scope, loc, 'set_env', required=True)

    def _push_ns(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        pushed = self._attr(attrs, 'namespace', scope, loc, 'push-ros-namespace', required=True)
        scope.namespace = _join_namespace(scope.namespace, pushed, loc)

    def _children(self, attrs: dict, loc: _Loc, tag: str) -> list[Any]:
        children = attrs.get('children', [])
        if not isinstance(children, list):
            raise loc.error(f'{tag} children must be a list of tags')
        return children

    def _group(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        scoped = attrs.get('scoped', True)
        if isinstance(scoped, str):
            scoped = _truthy(self._template(scoped, scope, loc, "group attribute 'scoped'"), loc, "'scoped'")
        elif not isinstance(scoped, bool):
            raise loc.error("group attribute 'scoped' must be true or false")
        # scoped (the default): configurations, environment and pushed namespace set inside stay inside
        self.run_entities(self._children(attrs, loc, 'group'), scope.copy() if scoped else scope, loc, delay)

    def _timer(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        if 'period' not in attrs:
            raise loc.error("timer needs the attribute 'period'")
        period = attrs['period']
        if isinstance(period, str):
            period = self._template(period, scope, loc, "timer attribute 'period'")
        try:
            seconds = float(period)
        except (TypeError, ValueError):
            raise loc.error(f"timer period must be a number of seconds, got {period!r}") from None
        if seconds < 0:
            raise loc.error(f'timer period must not be negative, got {seconds}')
        self.run_entities(self._children(attrs, loc, 'timer'), scope, loc, delay + seconds)

    def _include(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        file = self._attr(attrs, 'file', scope, loc, 'include', required=True)
        path = Path(file)
        if not file.endswith('.launch.yaml'):
            raise loc.error(f'include of {file}: only YAML launch files (*.launch.yaml) are supported by this '
                            'launcher')
        if not path.is_file():
            raise loc.error(f'included launch file {file} does not exist')
        passed: dict[str, str] = {}
        for k, entry in enumerate(attrs.get('arg') or []):
            eloc = loc.entry('arg', k)
            if not isinstance(entry, dict) or set(entry) - {'name', 'value'} or 'name' not in entry \
                    or 'value' not in entry:
                raise eloc.error(f'include arg entries need exactly name and value, got {entry!r}')
            passed[self._template(entry['name'], scope, eloc, 'include arg name')] = \
                self._template(entry['value'], scope, eloc, 'include arg value')
        # As IncludeLaunchDescription: the included file's unconditional args without a default must be
        # passed by this include, even when the parent has a value of that name.
        for k, item in enumerate(load_launch_yaml(path)):
            tag, body = _tag_of(item, _Loc(str(path), 'launch'), k)
            required = tag == 'arg' and isinstance(body, dict) and 'default' not in body \
                and not set(body) & set(_CONDITION)
            if required and body.get('name') not in passed:
                raise loc.error(f"include of {file}: required argument '{body.get('name')}' "
                                f"({body.get('description', 'no description')}) is not passed; given: "
                                f'{sorted(passed)}')
        # Not scoped, as in Jazzy: what the included file sets stays set. Wrap it in a group to scope it.
        scope.configs.update(passed)
        self.run_file(path, scope, delay)

    def _node(self, attrs: dict, scope: _Scope, loc: _Loc, delay: float) -> None:
        a = {k: self._attr(attrs, k, scope, loc, 'node') for k in
             ('pkg', 'exec', 'name', 'namespace', 'exec_name', 'output', 'cwd', 'on_exit')}
        exe = a['exec']
        if not exe:
            raise loc.error("node needs the attribute 'exec'")
        package = a['pkg']
        output = a['output'] or 'log'
        if output not in OUTPUT_MODES:
            raise loc.error(f"node output must be one of {', '.join(OUTPUT_MODES)}, got {output!r}")
        if a['on_exit'] not in (None, 'shutdown'):
            raise loc.error(f"node on_exit supports only 'shutdown', got {a['on_exit']!r}")
        name = a['name']
        if name is not None and not _NAME.fullmatch(name):
            raise loc.error(f'invalid node name {name!r} (letters, digits and _, not starting with a digit)')
        namespace = scope.namespace if a['namespace'] is None else _join_namespace(scope.namespace, a['namespace'],
                                                                                   loc)
        path, problem = self._locate(package, exe)
        ros_args: list[str] = []
        if name is not None:
            ros_args += ['-r', f'__node:={name}']
        if namespace is not None:
            ros_args += ['-r', f'__ns:={namespace}']
        param_args, params_problem = self._parameters(attrs.get('param') or [], scope, loc)
        ros_args += param_args + self._remaps(attrs.get('remap') or [], scope, loc)
        env = self._environment(attrs.get('env') or [], scope, loc)
        args = self._command_line(attrs.get('args'), scope, loc, 'args')
        extra_ros = self._command_line(attrs.get('ros_args'), scope, loc, 'ros_args')
        cmd = [str(path), *args]
        if extra_ros or ros_args:
            cmd += ['--ros-args', *extra_ros, *ros_args]
        fqn = None if name is None else ((namespace.rstrip('/') if namespace else '') + '/' + name)
        self.processes.append(ProcessSpec(
            label=self._unique_label(name or a['exec_name'] or Path(exe).name), package=package, executable=exe,
            cmd=cmd, env=env, output=output, on_exit_shutdown=a['on_exit'] == 'shutdown', delay=delay, cwd=a['cwd'],
            node_name=fqn, source=f'{loc.file}: {loc.path}', problem=problem or params_problem))

    def _locate(self, package: str | None, exe: str) -> tuple[Path, str | None]:
        """The executable's path, and why it cannot run (None: it can, as far as we checked)."""
        if package is None:   # launch_ros: exec alone is a path or a name on PATH
            found = shutil.which(exe)
            if not found:
                return Path(exe), f"executable '{exe}' not found on PATH (and no pkg given)"
            return Path(found), None
        try:
            path = executable_path(self.index, package, exe)
        except LookupError:
            return (Path(f'<{package}>') / 'lib' / package / exe,
                    f"package '{package}' not found (is the workspace built and sourced?)")
        if self.check_files and not (path.is_file() and os.access(path, os.X_OK)):
            return path, f"package '{package}' has no executable '{exe}' (looked for {path})"
        return path, None

    def _parameters(self, entries: list[Any], scope: _Scope, loc: _Loc) -> tuple[list[str], str | None]:
        """``--params-file`` / ``-p`` arguments of a node's param entries, and a missing params file if any."""
        out: list[str] = []
        problem = None
        for k, entry in enumerate(entries):
            eloc = loc.entry('param', k)
            if not isinstance(entry, dict):
                raise eloc.error(f'param entries must be mappings (name/value or from), got {entry!r}')
            if set(entry) == {'from'}:
                params_file = self._template(entry['from'], scope, eloc, "param 'from'")
                if self.check_files and not Path(params_file).is_file() and problem is None:
                    problem = f'params file {params_file} does not exist'
                out += ['--params-file', params_file]
            elif set(entry) == {'name', 'value'}:
                pname = self._template(entry['name'], scope, eloc, 'param name')
                if not pname:
                    raise eloc.error('param name must not be empty')
                value = self._param_value(entry['value'], scope, eloc, f"param '{pname}' value")
                out += ['-p', f'{pname}:={render_parameter_value(value)}']
            else:
                raise eloc.error(f'a param entry is either {{name, value}} or {{from}}, got keys {sorted(entry)}')
        return out, problem

    def _remaps(self, entries: list[Any], scope: _Scope, loc: _Loc) -> list[str]:
        out: list[str] = []
        for k, entry in enumerate(entries):
            eloc = loc.entry('remap', k)
            if not isinstance(entry, dict) or set(entry) != {'from', 'to'}:
                raise eloc.error(f'remap entries need exactly from and to, got {entry!r}')
            src = self._template(entry['from'], scope, eloc, 'remap from')
            dst = self._template(entry['to'], scope, eloc, 'remap to')
            if not src or not dst:
                raise eloc.error(f'remap from/to must not be empty (from {src!r} to {dst!r})')
            if src != dst:   # a name remapped onto itself is a no-op for rcl: keep command lines readable
                out += ['-r', f'{src}:={dst}']
        return out

    def _environment(self, entries: list[Any], scope: _Scope, loc: _Loc) -> dict[str, str]:
        env = dict(scope.env)
        for k, entry in enumerate(entries):
            eloc = loc.entry('env', k)
            if not isinstance(entry, dict) or set(entry) != {'name', 'value'}:
                raise eloc.error(f'env entries need exactly name and value, got {entry!r}')
            env[self._template(entry['name'], scope, eloc, 'env name')] = \
                self._template(entry['value'], scope, eloc, 'env value')
        return env

    def _unique_label(self, label: str) -> str:
        """``label``, or ``label-2``, ``label-3``, ... when another process has it."""
        taken = {p.label for p in self.processes}
        unique, n = label, 2
        while unique in taken:
            unique, n = f'{label}-{n}', n + 1
        return unique

    def _command_line(self, value: Any, scope: _Scope, loc: _Loc, what: str) -> list[str]:
        if value is None:
            return []
        if not isinstance(value, str):
            raise loc.error(f'node {what} must be one string of space-separated arguments, got {value!r}')
        try:
            pieces = split_command_line(parse_template(value))
        except LaunchError as exc:
            raise loc.error(f'node {what}: {exc}') from None
        return [self._eval(p, scope, loc) for p in pieces]


def _join_namespace(current: str | None, pushed: str, loc: _Loc) -> str:
    """launch_ros's rule: an absolute namespace replaces, a relative one is appended to the pushed one."""
    ns = pushed if pushed.startswith('/') else f'{(current or "").rstrip("/")}/{pushed}'
    ns = '/' + '/'.join(p for p in ns.split('/') if p) if ns.strip('/') else '/'
    if not _NAMESPACE.fullmatch(ns):
        raise loc.error(f'invalid namespace {ns!r} (segments of letters, digits and _, not starting with a digit)')
    return ns


def parse_cli_arguments(items: list[str]) -> dict[str, str]:
    """``name:=value`` launch arguments from the command line."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition(':=')
        if not sep or not _ARG_NAME.fullmatch(name):
            raise LaunchError(f"launch arguments are name:=value, got {item!r}")
        out[name] = value
    return out


def resolve(path: str | Path, arguments: Mapping[str, str] | None = None, *,
            index: PackageIndex | None = None, environ: Mapping[str, str] | None = None,
            check_files: bool = True) -> LaunchPlan:
    """Run the launch file's tags with ``arguments`` (the ``name:=value`` pairs) and return the plan.

    Raises ``LaunchError`` for anything that makes the file unusable (syntax, unsupported tag, missing
    required argument, unknown substitution or package in a substitution). A node whose package,
    executable or params file is missing is kept in the plan with ``problem`` set, so ``--print``
    can show it; ``check_files=False`` skips the file checks altogether.
    """
    path = Path(path)
    if not path.name.endswith('.launch.yaml'):
        raise LaunchError(f'{path}: only YAML launch files (*.launch.yaml) are supported by this launcher '
                          '(ros2 launch also reads .launch.py and .launch.xml)')
    resolver = _Resolver(index or AmentIndex(), os.environ if environ is None else environ, check_files)
    cli = dict(arguments or {})
    scope = _Scope(configs=dict(cli), env={}, namespace=None)
    resolver.run_file(path, scope, 0.0)
    declared = {d.name for d in resolver.declared}
    warnings = [f"launch argument '{n}' is not declared by {path.name} or the files it includes"
                for n in cli if n not in declared]
    seen: dict[str, str] = {}
    for p in resolver.processes:
        if p.node_name and p.node_name in seen:
            warnings.append(f'two nodes are named {p.node_name} ({seen[p.node_name]} and {p.label})')
        elif p.node_name:
            seen[p.node_name] = p.label
    return LaunchPlan(file=str(path), processes=resolver.processes, arguments=scope.configs,
                      declared=resolver.declared, warnings=[*resolver.warnings, *warnings])


def find_launch_file(package: str, file_name: str, index: PackageIndex | None = None) -> Path:
    """``ros2 launch <package> <file_name>``: the file in ``share/<package>/launch/``, else anywhere in the
    package's share directory (one match only)."""
    index = index or AmentIndex()
    try:
        share = index.share(package)
    except LookupError:
        raise LaunchError(f"package '{package}' not found (is the workspace built and sourced?)") from None
    direct = share / 'launch' / file_name
    if direct.is_file():
        return direct
    matches = sorted(p for p in share.rglob(file_name) if p.is_file())
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise LaunchError(f"package '{package}' has several files named {file_name}: "
                          + ', '.join(map(str, matches)))
    available = sorted(p.name for p in share.rglob('*.launch.yaml'))
    raise LaunchError(f"package '{package}' has no launch file {file_name} (in {share}); available: "
                      + (', '.join(available) or 'none'))


def declared_arguments(path: str | Path) -> list[ArgDecl]:
    """The ``arg`` tags of one file's top level, unexpanded (``--show-args``; needs no values)."""
    out = []
    for k, item in enumerate(load_launch_yaml(path)):
        tag, body = _tag_of(item, _Loc(str(path), 'launch'), k)
        if tag == 'arg' and isinstance(body, dict):
            out.append(ArgDecl(str(body.get('name')), body.get('default'), str(body.get('description', '')),
                               str(path)))
    return out


def shell_quote(arg: str) -> str:
    """``shlex.quote``, but ``"x:=''"`` rather than ``'x:='"'"''"'"''`` for the quoted-string parameters."""
    quoted = shlex.quote(arg)
    if quoted != arg and "'" in arg and not set(arg) & set('"$`\\!'):
        return f'"{arg}"'
    return quoted


def format_plan(plan: LaunchPlan) -> str:
    """What ``--print`` shows: the arguments, then one shell-quoted command line per process."""
    lines = [f'# {plan.file}']
    if plan.arguments:
        lines.append('# launch arguments: ' + ' '.join(shell_quote(f'{k}:={v}') for k, v in plan.arguments.items()))
    for w in plan.warnings:
        lines.append(f'# warning: {w}')
    for p in plan.processes:
        lines.append('')
        extra = [f'output {p.output}']
        if p.delay:
            extra.append(f'starts after {p.delay:g} s')
        if p.on_exit_shutdown:
            extra.append('its exit stops the launch')
        lines.append(f'# [{p.label}] {p.package or "-"}/{p.executable} ({", ".join(extra)}) from {p.source}')
        if p.problem:
            lines.append(f'# MISSING: {p.problem}')
        prefix = ''
        if p.env:
            prefix = ' '.join(shell_quote(f'{k}={v}') for k, v in p.env.items()) + ' '
        if p.cwd:
            prefix = f'cd {shlex.quote(p.cwd)} && {prefix}'
        lines.append(prefix + ' '.join(shell_quote(c) for c in p.cmd))
    return '\n'.join(lines) + '\n'
