"""The trace review page: inspect recordings, mark corrections, run repair, save the result.

``sortsketch review [RECORDING... | DIR | FOLDER] [--sketch SKETCH] [--port P]`` serves
the page on 127.0.0.1 (the command is :mod:`sortsketch.cli.review`). A behaviour FOLDER
(one with ``recordings/``; see :mod:`sortsketch.behaviour.folder`) is reviewed with its
own sketch, and the page's Save writes its ``holes.json`` and ``posterior.npz``.
``--host`` beyond loopback needs ``--allow-remote`` and then an access token (printed
once in the page's URL, or given with ``--token``). The logic lives in
:mod:`sortsketch.review.api`, the HTTP layer in :mod:`sortsketch.review.server`, the
access policy in :mod:`sortsketch.netguard`.
"""

from __future__ import annotations

from sortsketch.review.api import ReviewSession

__all__ = ["ReviewSession"]
