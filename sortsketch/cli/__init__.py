"""The ``sortsketch`` command line.

Each sub-command is a small function over the library, in one module per command
group (:mod:`~sortsketch.cli.language`, :mod:`~sortsketch.cli.repair`,
:mod:`~sortsketch.cli.interop`, :mod:`~sortsketch.cli.experiment`,
:mod:`~sortsketch.cli.review`, :mod:`~sortsketch.cli.runtime`,
:mod:`~sortsketch.cli.behaviour`), each with a ``register(subparsers)``; the flags and
formatting they share are in :mod:`~sortsketch.cli.flags`. This module builds the parser
and maps every user error (:class:`SortsketchError`) to one line on stderr and exit
status 2. Sketch errors keep their source line and caret. Library modules never import
from here.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from typing import Any, NoReturn

from sortsketch.cli import behaviour, experiment, interop, language, repair, review, runtime
from sortsketch.errors import SortsketchError

__all__ = ["EXIT_USAGE", "build_parser", "main"]

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line (exit 2), without the usage block."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(EXIT_USAGE)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    sys.stderr.write(f"sortsketch: warning: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``sortsketch`` parser with every command group registered, in help order.

    ``behaviour`` comes after ``language``: it adds ``--user`` and ``--scenario`` to
    ``check``.
    """
    parser = _Parser(
        prog="sortsketch",
        description="Write social-robot behaviours as sketches; repair them from user feedback.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for group in (language, repair, interop, experiment, review, runtime, behaviour):
        group.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sortsketch`` console script."""
    warnings.showwarning = _show_warning
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # a bad flag (one line already written) or --help
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    try:
        return int(args.run(args))
    except SortsketchError as e:
        message = str(e)
        if "error:" not in message.split("\n", 1)[0]:
            message = f"sortsketch: error: {message}"
        sys.stderr.write(message + "\n")
        return EXIT_USAGE
    except KeyboardInterrupt:
        sys.stderr.write("sortsketch: interrupted\n")
        return 130
    except BrokenPipeError:
        return 0
