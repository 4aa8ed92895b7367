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
import queue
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

    :meth:`write` only queues the text (a ``queue.SimpleQueue`` put: no lock, no thread
    start on the caller's side). Texts that arrive while a write is under way are
    coalesced: only the newest is written next (``superseded`` counts the others), so a
    slow disk delays the file, never the caller. The file on disk is always one whole text
    that was given, the previous or a newer one. The thread starts with the writer and
    waits in the queue; :meth:`close` (or the end of the process: it is a daemon) ends it.
    Call :meth:`flush` where the file must be current (end of stream, clean-up). The first
    ``OSError`` is kept in ``error`` (the caller reports it; writing goes on).
    """

    def __init__(self, path):
        self.path = Path(path)
        self.error: OSError | None = None
        self.written = 0
        self.superseded = 0
        self._queue = queue.SimpleQueue()
        self._given = 0       # texts queued (the caller's count)
        self._done = 0        # of them, written, failed or superseded (the thread's)
        self._cond = threading.Condition()
        self._made_dir = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="state-file", daemon=True)
        self._thread.start()

    def write(self, text: str) -> None:
        """Queue ``text`` to replace the file; returns at once (after :meth:`close`: writes
        it here)."""
        self._given += 1
        if self._closed:
            self._write_counted(text)
            self._done = self._given
            return
        self._queue.put((self._given, text))

    def flush(self, timeout: float | None = 10.0) -> bool:
        """Wait until every text given so far is on disk (or failed); False on timeout."""
        given = self._given
        with self._cond:
            return self._cond.wait_for(lambda: self._done >= given, timeout)

    def close(self, timeout: float = 10.0) -> None:
        """Write what is queued, then end the thread."""
        if not self._closed:
            self._closed = True
            self._queue.put(None)
            self._thread.join(timeout)

    def _write_counted(self, text: str) -> None:
        try:
            self._write_now(text)
            self.written += 1
        except OSError as exc:
            if self.error is None:
                self.error = exc

    def _write_now(self, text: str) -> None:
        if not self._made_dir:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._made_dir = True
        write_text_atomic(self.path, text)

    def _run(self) -> None:
        q = self._queue
        while True:
            item = q.get()
            end = item is None
            while not end:  # the newest of what is queued
                try:
                    nxt = q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    end = True
                else:
                    self.superseded += 1
                    item = nxt
            if item is not None:
                seq, text = item
                self._write_counted(text)
                with self._cond:
                    self._done = seq
                    self._cond.notify_all()
            if end:
                return
