"""Output files whole or not at all.

A result file is written to ``<name>.partial`` beside it, flushed and fsynced (a full
disk shows here, not after the rename), then renamed over ``<name>``; any failure or
interrupt removes the partial file and re-raises. An interrupted run therefore never
leaves a half-written file under a final name (docs/reliability.md).

:class:`LatestTextWriter` does the same off the caller's thread, for a file rewritten
often while the caller must not wait for the disk (the node's restart state).
"""

from __future__ import annotations

import os
import threading
from contextlib import contextmanager
from pathlib import Path

__all__ = ["LatestTextWriter", "atomic_file", "write_text_atomic"]


@contextmanager
def atomic_file(path, mode: str = "w", *, partial_name: str | None = None, **open_kw):
    """``with atomic_file(path) as fh: ...``: ``fh`` is the open ``<path>.partial`` (or
    ``partial_name`` beside it); on a normal exit it becomes ``path``, on any exception it
    is removed."""
    path = Path(path)
    tmp = path.with_name(partial_name or path.name + ".partial")
    try:
        with open(tmp, mode, **open_kw) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path, text: str) -> None:
    """``path`` holds ``text`` whole, or is left as it was."""
    with atomic_file(path) as fh:
        fh.write(text)


class LatestTextWriter:
    """Keeps ``path`` holding the newest text given to :meth:`write`, written atomically
    (:func:`write_text_atomic`) by a thread of its own, so the caller never waits for the
    disk: the node's state file, rewritten at every risk update of an impact, cost its
    receive loop 0.2-0.9 ms a write on this machine's disk (docs/realtime.md, round 11).

    Texts that arrive while a write is under way are coalesced: only the newest is
    written next (``superseded`` counts the others), so a slow disk delays the file, never
    the caller, and memory holds at most one pending text. The file on disk is always one
    whole text that was given, the previous or a newer one. The thread starts on demand and
    ends after ``idle_s`` without work (nothing outlives its use); it is a daemon, so
    call :meth:`flush` where the file must be current (end of stream, clean-up). The first
    ``OSError`` is kept in ``error`` (the caller reports it; writing goes on).
    """

    def __init__(self, path, idle_s: float = 1.0):
        self.path = Path(path)
        self.idle_s = float(idle_s)
        self.error: OSError | None = None
        self.written = 0
        self.superseded = 0
        self._cond = threading.Condition()
        self._pending: str | None = None
        self._busy = False
        self._thread: threading.Thread | None = None
        self._made_dir = False

    def write(self, text: str) -> None:
        """Queue ``text`` to replace the file; returns at once."""
        with self._cond:
            if self._pending is not None:
                self.superseded += 1
            self._pending = text
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="state-file", daemon=True)
                self._thread.start()
            else:
                self._cond.notify()

    def flush(self, timeout: float | None = 10.0) -> bool:
        """Wait until every text given so far is on disk (or failed); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._pending is None and not self._busy, timeout)

    def _write_now(self, text: str) -> None:
        if not self._made_dir:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._made_dir = True
        write_text_atomic(self.path, text)

    def _run(self) -> None:
        cond = self._cond
        while True:
            with cond:
                if not cond.wait_for(lambda: self._pending is not None, self.idle_s):
                    self._thread = None  # idle: the next write starts a new thread
                    return
                text, self._pending = self._pending, None
                self._busy = True
            try:
                self._write_now(text)
                self.written += 1
            except OSError as exc:
                if self.error is None:
                    self.error = exc
            finally:
                with cond:
                    self._busy = False
                    cond.notify_all()
