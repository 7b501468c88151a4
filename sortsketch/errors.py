"""Typed exceptions for everything a user can get wrong.

Every error a person can cause (a bad sketch, a malformed trace, a flag out of
range) is a :class:`SortsketchError`. The CLI catches exactly this family,
prints ``str(error)`` on one line (sketch diagnostics add the source line and a
caret) and exits with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from dataclasses import dataclass


class SortsketchError(Exception):
    """Base class of user-facing errors (exit status 2 in the CLI)."""


@dataclass(frozen=True)
class Span:
    """A stretch of a source file: where it starts and, when known, where it ends.

    ``line``/``column`` (1-based) are the first character. AST nodes also know
    their end: ``end_line``/``end_column`` are the position just past the last
    character (lark's convention) and ``start_pos``/``end_pos`` the offsets of
    the first character and just past the last, for slicing the source
    (:func:`sortsketch.language.ast.source_text`). A span made from a position
    alone (most error locations) has ``end_line == 0`` and offsets of -1.
    """

    line: int
    column: int
    end_line: int = 0
    end_column: int = 0
    start_pos: int = -1
    end_pos: int = -1

    @property
    def point(self) -> Span:
        """Only the start of this span (the position a message points at)."""
        return Span(self.line, self.column)


class SketchError(SortsketchError):
    """An error in a sketch, located at a line and column of its source.

    ``str()`` gives ``FILE:LINE:COL: error: MESSAGE``, then the offending source
    line and a caret under the column, as compilers do.
    """

    def __init__(self, message: str, span: Span, filename: str = "<sketch>", source: str = ""):
        """An error saying ``message`` at ``span`` of ``source`` (the text of ``filename``).

        Without ``source`` (the default) the message has no source line and caret.
        """
        self.message = message
        self.span = span
        self.filename = filename
        self.source = source
        super().__init__(self.render())

    def located(self, filename: str, source: str) -> SketchError:
        """The same error, attributed to a file and its text."""
        return type(self)(self.message, self.span, filename, source)

    def render(self) -> str:
        """``FILE:LINE:COL: error: MESSAGE``, the source line and a caret (if it is known)."""
        head = f"{self.filename}:{self.span.line}:{self.span.column}: error: {self.message}"
        lines = self.source.splitlines()
        if not 1 <= self.span.line <= len(lines):
            return head
        text = lines[self.span.line - 1].expandtabs(1)
        caret = " " * (self.span.column - 1) + "^"
        return f"{head}\n{text}\n{caret}"


class SketchErrors(SortsketchError):  # noqa: N818 (several errors, named for what it holds)
    """Several sketch errors found in one pass of the checker, in source order."""

    def __init__(self, errors: list[SketchError]):
        """Hold ``errors``; ``str()`` joins their messages, one per line."""
        self.errors = errors
        super().__init__("\n".join(str(e) for e in errors))


class SketchRuntimeError(SortsketchError):
    """An error while running a sketch (e.g. a list index out of range), naming the tick."""


class TraceFormatError(SortsketchError):
    """A malformed trace, recording, target or corrections file, located by file and line."""

    def __init__(self, filename: str, line: int | None, message: str):
        """``FILE:LINE: error: MESSAGE``, or ``FILE: error: MESSAGE`` when ``line`` is None."""
        self.filename = filename
        self.line = line
        self.message = message
        where = f"{filename}:{line}" if line is not None else filename
        super().__init__(f"{where}: error: {message}")


class UsageError(SortsketchError):
    """A bad command-line value (unknown hole, value of the wrong type, ...)."""
