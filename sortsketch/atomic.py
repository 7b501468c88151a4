"""Atomic file replacement: readers see the old file or the new one, never half of one.

Used for everything saved whole (posteriors, corrections, rewritten sketches):
the bytes go to a temporary file in the target's folder, are fsynced, and
replace the target with ``os.replace`` (atomic on POSIX and Windows); then the
folder is fsynced so the rename itself survives a power cut. A crash or Ctrl-C
at any point leaves the previous file intact.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from sortsketch.errors import SortsketchError


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically."""
    target = Path(os.fspath(path))
    folder = target.parent
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as e:
        raise SortsketchError(f"{target}: cannot write: {e.strerror}") from None
    try:
        # mkstemp makes the file private; give it the mode a plain write would have
        os.chmod(tmp, target.stat().st_mode & 0o7777 if target.exists() else 0o644)
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Replace ``path`` by UTF-8 ``text`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))
