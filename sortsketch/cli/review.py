"""``review``: serve the trace review page (:mod:`sortsketch.review`)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from sortsketch.cli.flags import add_window_flag

__all__ = ["cmd_review", "register"]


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
    from sortsketch.review.api import ReviewSession, behaviour_folder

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


def register(sub: Any) -> None:
    """Register ``review`` on the CLI's sub-parsers."""
    p = sub.add_parser("review", help="serve the trace review page")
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
