"""One builder at a time: exclusive advisory locks (``fcntl.flock``) on files in ``OUT/.work``.

A shard's builder holds ``OUT/.work/<shard>.lock`` for the whole life of the shard (journal,
child restarts, temporary file, rename, marker); the coordinator holds ``OUT/.work/build.lock``
while it reads or writes the folder-level files. The OS drops a flock when its holder dies, so
there is no stale lock to clean up and lock files are never deleted. The holder writes
``<pid>@<host>`` into the file so that a waiter can say whom it waits for.

Shared file systems: Linux emulates flock over NFS with whole-file POSIX locks, which every
client sees on NFSv4 and on NFSv3 with ``lockd``/``statd`` running; a mount with ``nolock`` or
``local_lock=flock|all`` keeps locks local to one host and must not be used for a folder that
several hosts build into (this cannot be detected from one host). A file system that refuses
flock (``ENOLCK``, ``EOPNOTSUPP``, ...) is detected and reported (``LockUnsupported``). POSIX
locks are per process, so threads of one process are serialized by an in-process mutex first.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from ..errors import ConfigError, DatagenError

#: flock errors that mean "this file system has no (working) locks"
UNSUPPORTED_ERRNOS = frozenset({errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EINVAL, errno.ENOSYS})
POLL_SECONDS = (0.02, 0.5)  # first and longest wait between two tries of a held lock

_mutexes: dict[str, threading.Lock] = {}
_mutexes_guard = threading.Lock()


class LockUnsupported(ConfigError):
    """The file system of the output folder does not support flock."""

    def __init__(self, path: Path, err: OSError):
        name = errno.errorcode.get(err.errno, str(err.errno))
        super().__init__(
            f"{path}: the file system does not support file locks (flock: {name}, {err.strerror}), so "
            f"concurrent builders could not be kept off each other's shards; use a folder on a file system "
            f"with locks (NFS: v4, or v3 with lockd, not mounted 'nolock'), or pass --no-lock if this "
            f"build is the only one writing the folder")


class LockTimeout(DatagenError):
    """The lock stayed held by another builder for longer than ``--lock-timeout``."""


def holder(path: str | os.PathLike) -> str:
    """Who holds (or last held) the lock file ``path``: ``"pid N on HOST"``, or ``"an unknown process"``."""
    try:
        text = Path(path).read_text().strip()
    except OSError:
        text = ""
    pid, _, host = text.partition("@")
    return f"pid {pid} on {host}" if pid.isdigit() and host else "an unknown process"


def _try_flock(fd: int, path: Path) -> bool:
    """Take the exclusive flock of ``fd`` if free; True when taken."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False
    except OSError as e:
        if e.errno in UNSUPPORTED_ERRNOS:
            raise LockUnsupported(path, e) from None
        raise


def probe(path: str | os.PathLike) -> None:
    """Check that the file system of ``path`` (a lock file, created if missing) supports flock;
    raises LockUnsupported when it does not. A lock held by someone else is a working lock."""
    with exclusive(path, blocking=False):
        pass


def _acquire(fd: int, path: Path, timeout: float | None, deadline: float | None, on_wait, blocking: bool) -> bool:
    wait, waited = POLL_SECONDS[0], False
    while not _try_flock(fd, path):
        if not blocking:
            return False
        if not waited and on_wait is not None:
            on_wait(holder(path))
        waited = True
        left = None if deadline is None else deadline - time.monotonic()
        if left is not None and left <= 0:
            raise LockTimeout(f"{path}: still held by {holder(path)} after {timeout:g} s (--lock-timeout)")
        time.sleep(wait if left is None else min(wait, left))
        wait = min(2 * wait, POLL_SECONDS[1])
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}@{socket.gethostname()}\n".encode(), 0)
    return True


@contextmanager
def exclusive(path: str | os.PathLike, timeout: float | None = None, on_wait=None, blocking: bool = True):
    """Hold the exclusive lock on ``path`` (created if missing) for the ``with`` block.

    ``timeout``: seconds to wait for a held lock (None: no limit), then LockTimeout naming the
    holder; ``on_wait(holder)`` is called once when the lock is found held. With
    ``blocking=False`` the block gets False at once when the lock is held (and runs without it:
    the caller must check), True when taken.
    """
    path = Path(path)
    with _mutexes_guard:
        mutex = _mutexes.setdefault(os.path.abspath(path), threading.Lock())
    deadline = None if timeout is None else time.monotonic() + timeout
    if not mutex.acquire(blocking=False):
        if not blocking:
            yield False
            return
        if on_wait is not None:
            on_wait(f"pid {os.getpid()} on {socket.gethostname()} (this process)")
        if not mutex.acquire(timeout=-1 if deadline is None else max(0.0, deadline - time.monotonic())):
            raise LockTimeout(f"{path}: still held by this process after {timeout:g} s (--lock-timeout)")
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)  # not inherited by child processes (PEP 446)
        try:
            yield _acquire(fd, path, timeout, deadline, on_wait, blocking)
        finally:
            os.close(fd)  # drops the flock
    finally:
        mutex.release()
