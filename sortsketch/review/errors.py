"""The review's two request errors, mapped by the server to HTTP 400 and 404."""

from __future__ import annotations

from sortsketch.errors import SortsketchError


class ReviewRequestError(SortsketchError):
    """A malformed request from the page (HTTP 400)."""


class NotFoundError(SortsketchError):
    """A request for a recording the session does not know (HTTP 404)."""
