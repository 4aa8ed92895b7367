"""Output files whole or not at all.

A result file is written to ``<name>.partial`` beside it, flushed and fsynced (a full
disk shows here, not after the rename), then renamed over ``<name>``; any failure or
interrupt removes the partial file and re-raises. An interrupted run therefore never
leaves a half-written file under a final name (docs/reliability.md).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_file", "write_text_atomic"]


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
