"""Atomic replacement: only regular files are replaced, temporaries never outlive a write."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from sortsketch.atomic import check_replaceable, locked, write_bytes_atomic, write_text_atomic
from sortsketch.errors import SortsketchError


def test_a_new_file_is_created_and_an_old_one_replaced_without_a_temporary(
    tmp_path: Path,
) -> None:
    path = tmp_path / "out.json"
    write_text_atomic(path, "one\n")
    write_text_atomic(path, "two\n")
    assert path.read_text() == "two\n"
    assert os.listdir(tmp_path) == ["out.json"]


def test_a_device_is_never_replaced() -> None:
    with pytest.raises(SortsketchError) as info:
        write_bytes_atomic("/dev/null", b"x")
    assert str(info.value) == "/dev/null: not a regular file (a device); refusing to replace it"
    assert Path("/dev/null").is_char_device()


def test_a_fifo_a_directory_and_a_symlink_are_refused_and_left_alone(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    folder = tmp_path / "folder"
    folder.mkdir()
    real = tmp_path / "real.txt"
    real.write_text("precious\n")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    for path, kind in ((fifo, "a FIFO"), (folder, "a directory"), (link, "a symbolic link")):
        with pytest.raises(SortsketchError) as info:
            write_text_atomic(path, "new\n")
        assert str(info.value) == f"{path}: not a regular file ({kind}); refusing to replace it"
    assert fifo.is_fifo() and folder.is_dir() and link.is_symlink()
    assert real.read_text() == "precious\n"
    assert sorted(os.listdir(tmp_path)) == ["fifo", "folder", "link.txt", "real.txt"]


def test_a_missing_folder_or_a_file_as_folder_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(SortsketchError) as info:
        write_text_atomic(tmp_path / "none" / "out.json", "x")
    assert str(info.value) == (
        f"{tmp_path / 'none' / 'out.json'}: cannot write: no such folder '{tmp_path / 'none'}'"
    )
    (tmp_path / "file").write_text("")
    with pytest.raises(SortsketchError) as info:
        write_text_atomic(tmp_path / "file" / "out.json", "x")
    assert str(info.value) == f"{tmp_path / 'file' / 'out.json'}: cannot write: a parent is not a folder"


def test_ctrl_c_during_the_write_removes_the_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "p.npz"
    path.write_bytes(b"old")

    def interrupted(fd: int) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_bytes_atomic(path, b"new" * 1000)
    monkeypatch.undo()
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["p.npz"]


KILLED_WRITER = """
import os, signal, sys
from sortsketch.atomic import write_bytes_atomic

real_fsync = os.fsync
def fsync_then_terminated(fd):
    real_fsync(fd)
    os.kill(os.getpid(), signal.SIGTERM)  # as `kill PID` would, mid-write
os.fsync = fsync_then_terminated
write_bytes_atomic(sys.argv[1], b"x" * 5_000_000)
print("survived")
"""


def test_sigterm_during_the_write_removes_the_temporary_and_still_ends_the_process(
    tmp_path: Path,
) -> None:
    path = tmp_path / "posterior.npz"
    path.write_bytes(b"old")
    proc = subprocess.run(
        [sys.executable, "-c", KILLED_WRITER, str(path)],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == -signal.SIGTERM
    assert proc.stdout == "" and proc.stderr == ""
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["posterior.npz"]


def test_writes_from_another_thread_work_and_leave_sigterm_alone(tmp_path: Path) -> None:
    errors: list[BaseException] = []

    def write() -> None:
        try:
            write_text_atomic(tmp_path / "t.json", "{}\n")
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    thread = threading.Thread(target=write)
    thread.start()
    thread.join(timeout=60)
    assert errors == []
    assert (tmp_path / "t.json").read_text() == "{}\n"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_check_replaceable_says_what_is_there(tmp_path: Path) -> None:
    assert check_replaceable(tmp_path / "new") is None
    (tmp_path / "old").write_text("x")
    info = check_replaceable(tmp_path / "old")
    assert info is not None and info.st_size == 1


def test_locked_makes_a_sidecar_lock_file_and_refuses_a_folder_there(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    with locked(path):
        assert (tmp_path / "p.npz.lock").is_file()
    (tmp_path / "q.npz.lock").mkdir()
    with pytest.raises(SortsketchError) as info, locked(tmp_path / "q.npz"):
        pass
    assert str(info.value).startswith(f"{tmp_path / 'q.npz.lock'}: ")


LOCK_HOLDER = """
import sys, time
from sortsketch.atomic import locked
with locked(sys.argv[1]):
    print("locked", flush=True)
    sys.stdin.readline()
"""


def test_a_second_process_waits_for_the_lock(tmp_path: Path) -> None:
    path = tmp_path / "p.npz"
    holder = subprocess.Popen(
        [sys.executable, "-c", LOCK_HOLDER, str(path)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    assert holder.stdout is not None and holder.stdin is not None
    assert holder.stdout.readline() == "locked\n"
    import fcntl

    fd = os.open(tmp_path / "p.npz.lock", os.O_RDWR)
    try:
        with pytest.raises(BlockingIOError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        holder.stdin.write("\n")
        holder.stdin.flush()
        assert holder.wait(timeout=120) == 0
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free once the holder is done
    finally:
        os.close(fd)


def test_the_next_write_removes_temporaries_of_killed_writers_only(tmp_path: Path) -> None:
    from sortsketch.atomic import remove_stale_temporaries

    path = tmp_path / "p.npz"
    path.write_bytes(b"old")
    dead = tmp_path / ".p.npz.99999999.abcd.tmp"  # no such process (above any pid_max)
    live = tmp_path / f".p.npz.{os.getppid()}.efgh.tmp"  # a writer still running
    other = tmp_path / ".q.npz.99999999.abcd.tmp"  # another file's
    for leftover in (dead, live, other):
        leftover.write_bytes(b"x" * 1000)
    write_bytes_atomic(path, b"new")
    assert path.read_bytes() == b"new"
    assert sorted(os.listdir(tmp_path)) == sorted(["p.npz", live.name, other.name])
    assert remove_stale_temporaries(tmp_path / "q.npz") == [other]


KILL_9_WRITER = """
import os, signal, sys
from sortsketch.atomic import write_bytes_atomic

os.fsync = lambda fd: os.kill(os.getpid(), signal.SIGKILL)  # killed mid-write: no cleanup
write_bytes_atomic(sys.argv[1], b"x" * 5_000_000)
"""


def test_a_temporary_left_by_kill_9_goes_at_the_next_save(tmp_path: Path) -> None:
    path = tmp_path / "posterior.npz"
    path.write_bytes(b"old")
    proc = subprocess.run([sys.executable, "-c", KILL_9_WRITER, str(path)], timeout=120)
    assert proc.returncode == -signal.SIGKILL
    left = [name for name in os.listdir(tmp_path) if name.endswith(".tmp")]
    assert len(left) == 1 and left[0].startswith(".posterior.npz.")
    assert path.read_bytes() == b"old"
    write_bytes_atomic(path, b"new")
    assert os.listdir(tmp_path) == ["posterior.npz"]
