"""The substitution grammar of ROS 2 launch files: ``$(name arg ...)`` templates and command-line splitting.

Pure module; ``launch_file`` evaluates what this parses.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass


class LaunchError(Exception):
    """Something is wrong with a launch file or its arguments; the message names the file and the tag."""


@dataclass(frozen=True)
class Text:
    """Literal text of a template."""

    text: str


@dataclass(frozen=True)
class Sub:
    """``$(name arg ...)``; each argument is itself a list of parts."""

    name: str
    args: tuple[tuple[Text | Sub, ...], ...]


Part = Text | Sub


class _TemplateParser:
    """Recursive descent over the frontend's substitution grammar (launch/frontend/grammar.lark).

    Top level: text and ``$(...)``; quotes are literal and ``\\`` escapes the next character. Inside
    ``$(name a b)``: arguments separated by spaces, each unquoted (up to a space or ``)``) or quoted with
    ``'...'`` / ``"..."`` (may be empty, may contain spaces and substitutions).
    """

    def __init__(self, text: str):
        self.s, self.i = text, 0

    def error(self, msg: str) -> LaunchError:
        return LaunchError(f'{msg} at character {self.i + 1} of {self.s!r}')

    def template(self) -> list[Part]:
        return self._parts(None, None)

    def _parts(self, stop, unterminated: str | None) -> list[Part]:
        """Text and substitutions up to a character where ``stop(c)`` (not consumed) or the end of the
        string, which is an error (``unterminated``) when a stop was expected."""
        parts: list[Part] = []
        buf: list[str] = []
        while True:
            if self.i >= len(self.s):
                if unterminated:
                    raise self.error(unterminated)
                break
            c = self.s[self.i]
            if stop is not None and stop(c):
                break
            if c == '\\' and self.i + 1 < len(self.s):
                buf.append(self.s[self.i + 1])
                self.i += 2
            elif self.s.startswith('$(', self.i):
                if buf:
                    parts.append(Text(''.join(buf)))
                    buf = []
                parts.append(self.substitution())
            else:
                buf.append(c)
                self.i += 1
        if buf:
            parts.append(Text(''.join(buf)))
        return parts

    def substitution(self) -> Sub:
        self.i += 2   # '$('
        m = re.compile(r'[A-Za-z][A-Za-z0-9_-]*').match(self.s, self.i)
        if m is None:
            raise self.error('expected a substitution name after "$("')
        self.i = m.end()
        args: list[tuple[Part, ...]] = []
        while True:
            if self.i >= len(self.s):
                raise self.error(f'unclosed "$({m.group()}"')
            c = self.s[self.i]
            if c == ')':
                self.i += 1
                return Sub(m.group(), tuple(args))
            if c != ' ':
                raise self.error(f'expected " " or ")" in "$({m.group()} ..."')
            while self.i < len(self.s) and self.s[self.i] == ' ':
                self.i += 1
            if self.i < len(self.s) and self.s[self.i] != ')':
                args.append(tuple(self.argument()))

    def argument(self) -> list[Part]:
        quote = self.s[self.i] if self.s[self.i] in '\'"' else None
        if quote:
            self.i += 1
            parts = self._parts(lambda c: c == quote, f'unclosed {quote} in a substitution argument')
            self.i += 1   # the closing quote
            return parts
        return self._parts(lambda c: c in ' )', 'unclosed "$("')


def parse_template(text: str) -> list[Part]:
    """Split ``text`` into literal text and substitutions (raises ``LaunchError`` on a syntax error)."""
    return _TemplateParser(text).template()


def split_command_line(parts: list[Part]) -> list[list[Part]]:
    """Split a template into arguments the way ``ExecuteProcess._parse_cmdline`` does: literal text is
    shell-split, substitution results are never split and stick to adjacent non-space text."""
    args: list[list[Part]] = []
    current: list[Part] = []
    for part in parts:
        if isinstance(part, Sub):
            current.append(part)
            continue
        try:
            tokens = shlex.split(part.text)
        except ValueError as exc:
            raise LaunchError(f'cannot split {part.text!r} into arguments: {exc}') from None
        if part.text[:1].isspace() and current:
            args.append(current)
            current = []
        for k, tok in enumerate(tokens):
            if k > 0:
                args.append(current)
                current = []
            current.append(Text(tok))
        if part.text[-1:].isspace() and current:
            args.append(current)
            current = []
    if current:
        args.append(current)
    return args
