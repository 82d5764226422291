"""Entry point of the ``hltp`` command.

Each subcommand lives in its own module of :mod:`hltp.cli` exposing
``register(subparsers) -> None`` (adds its parser, sets ``func``) and is listed in
:data:`SUBCOMMANDS`. Errors that hltp raises on purpose (:class:`~hltp.errors.HltpError`)
print as one line on stderr with exit code 2; no traceback. So does an operating-system
error about a path (a disk that filled up, a folder removed while writing). Ctrl-C exits
with 130 and one line (for ``train``: where the last checkpoint is, how to resume).

A mistyped option is reported by the subcommand it was given to: that subcommand's usage, the
option, the closest option it has ("did you mean --epochs?") and exit code 2. A mistyped
subcommand or choice gets the closest one suggested the same way.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import os
import re
import sys
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import NoReturn

from hltp import __version__
from hltp.errors import HltpError, HltpWarning
from hltp.runtime import add_threads_argument, apply_threads

SUBCOMMANDS: tuple[str, ...] = (
    "convert",
    "simulate",
    "prepare",
    "train",
    "evaluate",
    "predict",
    "export",
    "plot",
    "demo",
    "experiment",
    "runs",
    "info",
)
"""Subcommand modules of :mod:`hltp.cli`, in help order; missing ones are skipped."""

COMPUTE_COMMANDS: frozenset[str] = frozenset(
    {"train", "evaluate", "predict", "plot", "demo", "experiment"}
)
"""Subcommands that run models: they take ``--threads`` (:mod:`hltp.runtime`)."""


class HltpArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that adds the closest valid value to an invalid choice."""

    def error(self, message: str) -> NoReturn:
        super().error(message + _choice_hint(message))


_INVALID_CHOICE = re.compile(r"invalid choice: '([^']*)' \(choose from (.*)\)")


def _choice_hint(message: str) -> str:
    """``"; did you mean 'train'?"`` for argparse's invalid-choice message, else ``""``."""
    found = _INVALID_CHOICE.search(message)
    if not found:
        return ""
    choices = re.findall(r"'([^']*)'", found.group(2))
    close = difflib.get_close_matches(found.group(1), choices, n=1, cutoff=0.5)
    return f"; did you mean '{close[0]}'?" if close else ""


def closest_option(parser: argparse.ArgumentParser, option: str) -> str | None:
    """The long option of ``parser`` closest to the mistyped ``option``, or None."""
    known = [name for name in parser._option_string_actions if name.startswith("--")]
    close = difflib.get_close_matches(option, known, n=1, cutoff=0.6)
    return close[0] if close else None


def _subcommand_parsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The parser of each subcommand, by name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _unknown_options(parser: argparse.ArgumentParser, tokens: Sequence[str]) -> list[str]:
    """The ``--name`` tokens that are neither an option of ``parser`` nor a prefix of one
    (argparse accepts unambiguous prefixes). Tokens after ``--`` are positional."""
    known = list(parser._option_string_actions)
    unknown = []
    for token in tokens:
        if token == "--":
            break
        if not token.startswith("--"):
            continue
        name = token.partition("=")[0]
        if not any(option.startswith(name) for option in known):
            unknown.append(name)
    return unknown


def reject_unknown_options(parser: argparse.ArgumentParser, tokens: Sequence[str]) -> None:
    """Stop with ``parser``'s usage, the first unknown option and the closest known one (exit
    code 2) when ``tokens`` hold an option ``parser`` does not have."""
    unknown = _unknown_options(parser, tokens)
    if unknown:
        suggestion = closest_option(parser, unknown[0])
        hint = f"; did you mean {suggestion}?" if suggestion else f"; see {parser.prog} --help"
        parser.error(f"unrecognized argument {unknown[0]}{hint}")


def parse_command_line(
    parser: argparse.ArgumentParser, argv: Sequence[str] | None
) -> argparse.Namespace:
    """Parse ``argv``; a mistake within a subcommand is reported with that subcommand's usage
    (argparse itself would show the top-level usage for an unknown option)."""
    tokens = list(sys.argv[1:] if argv is None else argv)
    subparsers = _subcommand_parsers(parser)
    command = next((i for i, t in enumerate(tokens) if not t.startswith("-")), -1)
    subparser = subparsers.get(tokens[command]) if command >= 0 else None
    if subparser is not None:
        reject_unknown_options(subparser, tokens[command + 1 :])
    args, extra = parser.parse_known_args(tokens)
    if extra:
        (subparser or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every available subcommand."""
    parser = HltpArgumentParser(
        prog="hltp",
        description="Human-Like Trajectory Prediction: data, training, evaluation.",
    )
    parser.add_argument("--version", action="version", version=f"hltp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"hltp.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"hltp.cli.{name}":
                continue
            raise
        module.register(sub)
        if name in COMPUTE_COMMANDS:
            add_threads_argument(sub.choices[name])
    return parser


def one_line(message: str) -> str:
    """``message`` on one line: its lines stripped and joined by spaces (a parser's
    multi-line excerpt included)."""
    return " ".join(line.strip() for line in message.splitlines() if line.strip())


@contextmanager
def own_warnings_as_lines(command: str) -> Iterator[None]:
    """Within: hltp's own warnings (:class:`~hltp.errors.HltpWarning`) print as one line,
    ``hltp COMMAND: warning: ...`` on stderr; other warnings as Python shows them."""
    original = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):  # type: ignore[no-untyped-def]
        if issubclass(category, HltpWarning):
            print(f"hltp {command}: warning: {one_line(str(message))}", file=sys.stderr)
        else:
            original(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = original


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``hltp`` command; returns the process exit code."""
    parser = build_parser()
    args = parse_command_line(parser, argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        if getattr(args, "threads", None) is not None:
            apply_threads(args.threads)
        with own_warnings_as_lines(args.command):
            return int(args.func(args) or 0)
    except HltpError as exc:
        print(f"hltp {args.command}: error: {one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        detail = f": {exc}" if str(exc) else ""
        print(f"hltp {args.command}: interrupted{detail}", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `hltp ... | head`: the reader went away; not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except OSError as exc:
        if exc.filename is None:  # not about a path the user gave: a bug, keep the traceback
            raise
        print(f"hltp {args.command}: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
