"""sortsketch: social-robot behaviours as program sketches, repaired from user feedback.

The public surface, small on purpose::

    import sortsketch
    program = sortsketch.load("storytelling")          # parse + check (once)
    states = sortsketch.run_trace(program, inputs, n_ticks, holes).states
    engine = sortsketch.VectorizedEngine(program)       # every grid point at once
    repaired, posterior = sortsketch.bayes(engine, examples, sortsketch.joint_prior(program))

Names are imported on first use, so ``import sortsketch`` stays cheap for the
command line.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "load": "sortsketch.language",
    "compile_source": "sortsketch.language",
    "Program": "sortsketch.language",
    "Interpreter": "sortsketch.engine.interpreter",
    "run_trace": "sortsketch.engine.interpreter",
    "VectorizedEngine": "sortsketch.engine.vectorized",
    "HoleGrid": "sortsketch.engine.vectorized",
    "Example": "sortsketch.repair",
    "search": "sortsketch.repair",
    "bayes": "sortsketch.repair",
    "joint_prior": "sortsketch.repair",
    "SortsketchError": "sortsketch.errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'sortsketch' has no attribute {name!r}")
