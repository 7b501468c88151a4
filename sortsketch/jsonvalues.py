"""Runtime values as JSON: what the CLI prints and the review API sends.

NaN and infinities have no JSON form and become null; numpy scalars become
Python ones; whole floats that stand for counts (a tick length) print as
integers.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def json_value(v: Any) -> Any:
    """A value as JSON: NaN/inf become null; numpy scalars become Python ones."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def json_number(x: float) -> int | float:
    """A whole float as a JSON integer (``100``, not ``100.0``)."""
    return int(x) if float(x).is_integer() else x
