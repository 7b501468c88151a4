"""The trace review page: inspect recordings, mark corrections, run repair, save the result.

``sortsketch review [RECORDING... | DIR | FOLDER] [--sketch SKETCH] [--port P]`` serves
the page on 127.0.0.1. A behaviour FOLDER (one with ``recordings/``; see
:mod:`sortsketch.behaviour.folder`) is reviewed with its own sketch, and the page's
Save writes its ``holes.json`` and ``posterior.npz``. ``--host`` beyond loopback needs ``--allow-remote`` and then an
access token (printed once in the page's URL, or given with ``--token``). The
logic lives in :mod:`sortsketch.review.api`, the HTTP layer in
:mod:`sortsketch.review.server`, the access policy in :mod:`sortsketch.netguard`.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sortsketch.review.api import ReviewSession

__all__ = ["ReviewSession", "add_review_command", "cmd_review"]


def cmd_review(args: argparse.Namespace) -> int:
    """Start the review server over the given recordings (blocks until SIGTERM or Ctrl-C).

    The address is checked before the recordings are read; the page's URL (with
    the token, if any) is printed once the port is bound.
    """
    from sortsketch.netguard import check_bind
    from sortsketch.review.server import serve

    token = check_bind(
        "review", args.host, args.port, allow_remote=args.allow_remote, token=args.token
    )
    from sortsketch.errors import SortsketchError
    from sortsketch.review.api import behaviour_folder

    paths = args.recordings or ["recordings"]
    behaviour = behaviour_folder(paths[0]) if len(paths) == 1 else None
    if behaviour is not None:
        if args.sketch is not None:
            raise SortsketchError(f"{paths[0]}: a behaviour folder is reviewed with its own "
                                  f"sketch ({behaviour.sketch.name}); drop --sketch")
        session = ReviewSession.for_behaviour(behaviour, args.window_ms)
    else:
        session = ReviewSession(paths, args.sketch, args.window_ms)
    session.setup()

    def announce(port: int) -> None:
        host = f"[{args.host}]" if ":" in args.host else args.host
        query = f"?token={token}" if token else ""
        sys.stderr.write(
            f"sortsketch review: {len(session.entries)} recordings; "
            f"open http://{host}:{port}/{query}\n"
        )
        sys.stderr.flush()

    serve(session, args.host, args.port, token, on_start=announce)
    sys.stderr.write("sortsketch review: stopped\n")
    return 0


def add_review_command(subparsers: Any) -> None:
    """Register ``review`` on the CLI's sub-command parsers."""
    from sortsketch.cli import add_window_flag

    p = subparsers.add_parser("review", help="serve the trace review page")
    p.add_argument(
        "recordings", metavar="RECORDING", nargs="*",
        help=".jsonl recordings, folders of them, or one behaviour folder "
             "(default: recordings/)",
    )
    p.add_argument("--sketch", metavar="SKETCH", help="sketch for every recording")
    p.add_argument("--port", type=int, default=8765, metavar="P")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    p.add_argument("--allow-remote", action="store_true",
                   help="serve beyond loopback (then every request needs the access token)")
    p.add_argument("--token", metavar="TOKEN",
                   help="the access token (16-256 URL-safe characters; default: a random "
                        "one when remote, none on loopback)")
    add_window_flag(p)
    p.set_defaults(run=cmd_review)
