"""Atomic file replacement: readers see the old file or the new one, never half of one.

Used for everything saved whole (posteriors, corrections, rewritten sketches):
the bytes go to a temporary file in the target's folder, are fsynced, and
replace the target with ``os.replace`` (atomic on POSIX and Windows); then the
folder is fsynced so the rename itself survives a power cut. A crash or Ctrl-C
at any point leaves the previous file intact.

Only a regular file (or a new path) is ever replaced: a directory, FIFO,
device, socket or symbolic link at the target is refused with one line
(``/dev/null: not a regular file (a device); refusing to replace it``), since
renaming over it would silently turn ``/dev/null`` into a file or cut a link.

The temporary file is removed on any exception (Ctrl-C included) and, in the
main thread of a process that has not set its own handler, on SIGTERM: the
signal is turned into an exception for the length of the write, and
re-delivered once the temporary is gone, so the process still dies of it.
Only SIGKILL or a power cut can leave a ``.NAME.PID.*.tmp`` file behind; the
next write of the same file removes it (:func:`remove_stale_temporaries`).

:func:`locked` serialises read-modify-write cycles of one file across
processes (two ``repair --prior F --save-posterior F`` running at once).
"""

from __future__ import annotations

import os
import signal
import stat
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType

from sortsketch.errors import SortsketchError
from sortsketch.limits import file_kind


class _Terminated(BaseException):  # noqa: N818 (a signal, not an error)
    """SIGTERM arrived during a write (raised by the temporary handler)."""


def check_replaceable(path: str | os.PathLike[str]) -> os.stat_result | None:
    """The target's ``lstat`` if it is a regular file, None if nothing is there.

    Raises:
        SortsketchError: ``PATH: not a regular file (a FIFO); refusing to replace it``.
    """
    target = os.fspath(path)
    try:
        info = os.lstat(target)
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        raise SortsketchError(f"{target}: cannot write: a parent is not a folder") from None
    except OSError as e:
        raise SortsketchError(f"{target}: cannot write: {e.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise SortsketchError(
            f"{target}: not a regular file ({file_kind(info.st_mode)}); refusing to replace it"
        )
    return info


def _check_folder(target: Path) -> None:
    """Raise the one-line error for a target whose folder is missing or not a folder."""
    folder = target.parent
    if not folder.is_dir():
        missing = not folder.exists()
        raise SortsketchError(
            f"{target}: cannot write: {'no such folder' if missing else 'not a folder'} '{folder}'"
        )


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Replace the regular file ``path`` (or create it) by ``data`` atomically.

    Raises:
        SortsketchError: the target is not a regular file, its folder is
            missing or not a folder, or the write fails (disk full, no
            permission); the old file, if any, is intact and no temporary is left.
    """
    target = Path(os.fspath(path))
    folder = target.parent
    existing = check_replaceable(target)
    _check_folder(target)
    remove_stale_temporaries(target)
    with _sigterm_cleans_up():
        try:
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=_temp_prefix(target), suffix=".tmp")
        except OSError as e:
            raise SortsketchError(f"{target}: cannot write: {e.strerror}") from None
        try:
            # mkstemp makes the file private; give it the mode a plain write would have
            os.chmod(tmp, existing.st_mode & 0o7777 if existing is not None else 0o644)
            with os.fdopen(fd, "wb") as handle:
                handle.write(data)
                handle.flush()
                os.fsync(handle.fileno())
            check_replaceable(target)  # again: something may have appeared meanwhile
            os.replace(tmp, target)
        except BaseException as e:
            Path(tmp).unlink(missing_ok=True)
            if isinstance(e, OSError):
                raise SortsketchError(f"{target}: cannot write: {e.strerror or e}") from None
            raise
    try:
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass  # some file systems cannot sync a folder; the rename is done
    finally:
        os.close(dir_fd)


def _temp_prefix(target: Path, pid: int | None = None) -> str:
    """``.NAME.PID.``: the temporaries of ``target`` name the process that writes them."""
    return f".{target.name}.{os.getpid() if pid is None else pid}."


def remove_stale_temporaries(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporaries of ``path`` left by writers that died (``kill -9``); return them.

    A temporary is ``.NAME.PID.XXXX.tmp``; it is stale when no process ``PID``
    exists on this machine (a live process, even another user's, keeps its
    own). Called before every write, so a killed save costs disk space only
    until the next save of the same file.
    """
    target = Path(os.fspath(path))
    prefix = f".{target.name}."
    removed: list[Path] = []
    try:
        names = os.listdir(target.parent)
    except OSError:
        return removed
    for name in names:
        if not (name.startswith(prefix) and name.endswith(".tmp")):
            continue
        pid_text = name[len(prefix) :].split(".", 1)[0]
        if not pid_text.isdigit() or _alive(int(pid_text)):
            continue
        stale = target.parent / name
        try:
            if stat.S_ISREG(os.lstat(stale).st_mode):
                stale.unlink()
                removed.append(stale)
        except OSError:
            pass  # gone already, or not ours to remove
    return removed


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` exists here (signal 0 checks without sending)."""
    if pid <= 0:
        return True  # not a process id we wrote: leave the file alone
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError):
        return True
    return True


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Replace ``path`` by UTF-8 ``text`` atomically (see :func:`write_bytes_atomic`)."""
    write_bytes_atomic(path, text.encode("utf-8"))


@contextmanager
def _sigterm_cleans_up() -> Iterator[None]:
    """Within the block, SIGTERM raises (so ``except``/``finally`` clean up), then kills.

    Only where Python allows it and nobody else chose: the main thread, with
    SIGTERM at its default action. Elsewhere the block runs unchanged.
    """
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    ):
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise _Terminated

    signal.signal(signal.SIGTERM, handler)
    try:
        yield
    except _Terminated:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)  # die of the signal, as without the handler
        raise  # only if the signal did not end the process
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


@contextmanager
def locked(path: str | os.PathLike[str]) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` across processes for the block.

    For read-modify-write cycles of one file (load a posterior, update it,
    save it): two processes each doing ``with locked(p): ...`` run their
    blocks one after the other, so neither update is lost. The lock is an
    ``fcntl.flock`` on a sidecar ``PATH.lock`` file, created if missing and
    left in place afterwards (removing it would race with a process about to
    lock it). It is released when the block ends or the process dies, so a
    killed holder never leaves it stuck. Blocks until the lock is free. Not
    reentrant: nesting ``locked(p)`` inside ``locked(p)`` deadlocks. POSIX
    only; advisory (it orders our own writers, not other programs).

    Call :func:`check_replaceable` on ``path`` first if it is to be
    replaced, so that nothing is created beside a device or a FIFO.

    Raises:
        SortsketchError: the folder is missing, or the lock file cannot be
            created (no permission) or is not a regular file.
    """
    import fcntl  # POSIX only; imported here so the module loads everywhere

    _check_folder(Path(os.fspath(path)))
    lock_path = f"{os.fspath(path)}.lock"
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(lock_path, flags | getattr(os, "O_NONBLOCK", 0), 0o644)
    except OSError as e:
        raise SortsketchError(f"{lock_path}: cannot create the lock file: {e.strerror}") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise SortsketchError(f"{lock_path}: the lock file is not a regular file")
        fcntl.flock(fd, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
