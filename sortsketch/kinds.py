"""The kinds a sketch declares its inputs and feedback taps with.

Plain ``Literal`` types, shared by the language (which checks them), the trace
tools (which sample recordings by them) and repair (which reads taps by them).
They live outside :mod:`sortsketch.language`, whose package loads the lark
parser, so that reading or sampling a trace does not pull the parser in.
"""

from __future__ import annotations

from typing import Literal

InputKind = Literal["number", "bool", "event"]
"""How an input is sampled per tick: a number, a bool, or an event that fires on a tick."""

FeedbackKind = Literal["back", "next"]
"""What a feedback tap means: Go back (the robot went wrong) or Next (it missed a step)."""

__all__ = ["FeedbackKind", "InputKind"]
