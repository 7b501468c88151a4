"""The state diagrams the review page shows, rendered by Graphviz and kept.

One SVG per sketch and hole values: recordings of one session share it. Node
ids are ``state-NAME``, edge ids ``edge-K``, as
:func:`sortsketch.review.explain.explain_tick` names the transition that fired.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Mapping
from typing import Any

from sortsketch.jsonvalues import json_value
from sortsketch.language import Program

DIAGRAM_CACHE = 16
"""State diagrams (one per sketch and hole values) the review server keeps rendered."""


class Diagrams:
    """Rendered diagrams, the last :data:`DIAGRAM_CACHE` of them; thread-safe.

    Args:
        dot: Graphviz's ``dot`` (name or path).
    """

    def __init__(self, dot: str = "dot"):
        """Start with no diagram rendered."""
        self.dot = dot
        self._svgs: dict[tuple[str, str], str] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        """How many diagrams are kept."""
        return len(self._svgs)

    def svg(self, program: Program, holes: Mapping[str, Any], recorded: bool = True) -> str:
        """The diagram of ``program`` with ``holes`` shown on its edges, as SVG.

        Args:
            program: the sketch.
            holes: the hole values to show.
            recorded: the holes are those a recording ran with, read leniently
                (see :func:`sortsketch.behaviour.diagram.to_dot`); else they must
                be on the holes' grids.

        Raises:
            GraphvizMissingError: Graphviz is not installed (the server answers 503).
        """
        from sortsketch.behaviour.diagram import render_svg, to_dot

        key = (program.content_hash,
               json.dumps({k: json_value(v) for k, v in holes.items()}, sort_keys=True))
        with self._lock:
            found = self._svgs.get(key)
        if found is not None:
            return found
        svg = render_svg(to_dot(program, holes, recorded=recorded), executable=self.dot)
        with self._lock:
            if len(self._svgs) >= DIAGRAM_CACHE:
                self._svgs.pop(next(iter(self._svgs)), None)
            self._svgs[key] = svg
        return svg
