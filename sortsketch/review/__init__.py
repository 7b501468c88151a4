"""The trace review page: inspect recordings, mark corrections, run repair, save the result.

``sortsketch review [RECORDING... | DIR] [--sketch SKETCH] [--port P]`` serves the
page on 127.0.0.1. The logic lives in :mod:`sortsketch.review.api`, the HTTP
layer in :mod:`sortsketch.review.server`.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sortsketch.review.api import ReviewSession

__all__ = ["ReviewSession", "add_review_command", "cmd_review"]


def cmd_review(args: argparse.Namespace) -> int:
    """Start the review server over the given recordings (blocks until Ctrl-C)."""
    from sortsketch.review.server import serve

    session = ReviewSession(args.recordings or ["recordings"], args.sketch, args.window_ms)
    session.setup()
    sys.stderr.write(
        f"sortsketch review: {len(session.entries)} recordings; "
        f"open http://{args.host}:{args.port}/\n"
    )
    serve(session, args.host, args.port)
    return 0


def add_review_command(subparsers: Any) -> None:
    """Register ``review`` on the CLI's sub-command parsers."""
    from sortsketch.cli import add_window_flag

    p = subparsers.add_parser("review", help="serve the trace review page")
    p.add_argument(
        "recordings", metavar="RECORDING", nargs="*",
        help=".jsonl recordings or folders of them (default: recordings/)",
    )
    p.add_argument("--sketch", metavar="SKETCH", help="sketch for every recording")
    p.add_argument("--port", type=int, default=8765, metavar="P")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    add_window_flag(p)
    p.set_defaults(run=cmd_review)
