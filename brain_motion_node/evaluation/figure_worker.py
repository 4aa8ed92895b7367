"""The report's figures drawn by a second process while ``evaluate`` goes on.

The drawing of a bag's figures (raster.py: a few tens of ms each) is not per-sample work,
but a user waits for it: on a machine with two cores it runs here, beside the evaluation,
instead of after it. :class:`FigureWorker` forks the evaluating process at the beginning of
``evaluate`` (the child has numpy and this package already: a new interpreter would spend
~0.2 s of CPU on start-up and imports, docs/performance.md "Fifth pass"; off Linux, or
where other Python threads run, it starts this module in a second interpreter,
``sys.executable -P -m``), sends it each bag's figure data (``report.FigureData``:
impact windows and a min/max overview, bounded in size) as soon as the bag is evaluated,
and at the end the summary for ``report.md`` and the distributions figure. The figures are
``report.plot_bag_figures``' and ``report.write_evaluation_report``'s, the same files as
drawn in-process (tests/test_report_figures.py). If the worker cannot be started or dies,
whatever it had not drawn is drawn in-process (the same functions): a slower run, never a
missing figure.

Protocol: pickled tuples on one pipe to the worker, pickled replies on another (its stdin
and stdout when started with ``-m``; its own prints go to stderr). Pickle is safe here, and
only here: both ends are this package, over the anonymous pipes evaluate creates for its
own child; no input file or socket is ever unpickled (tests/test_inputs_are_data.py allows
this one module).
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
from pathlib import Path


class FigureWorkerError(Exception):
    """The worker's process failed (not a drawing error): draw in-process instead."""


def _exc_info(exc: BaseException) -> tuple:
    if isinstance(exc, OSError):
        return ("OSError", exc.errno, exc.strerror or str(exc), exc.filename)
    return (type(exc).__name__, str(exc))


def _raise(info: tuple):
    if info[0] == "OSError":
        raise OSError(info[1], info[2], info[3])
    raise RuntimeError(f"{info[0]}: {info[1]}")


class _Forked:
    """The part of ``subprocess.Popen`` that :class:`FigureWorker` uses, for a forked child."""

    def __init__(self, pid: int, stdin, stdout):
        self.pid, self.stdin, self.stdout = pid, stdin, stdout
        self.returncode = None

    def poll(self):
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def kill(self) -> None:
        if self.returncode is None:
            try:
                os.kill(self.pid, 9)
            except ProcessLookupError:
                pass

    def wait(self):
        if self.returncode is None:
            self.returncode = os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])
        return self.returncode


def _fork_worker():
    """Fork the drawing process (runs :func:`main` on two pipes); None off Linux (fork is
    not safe after some system libraries on macOS) or where other Python threads run (a
    fork copies only the calling thread: a lock another thread holds would stay locked in
    the child)."""
    threading = sys.modules.get("threading")
    if not sys.platform.startswith("linux") or (threading is not None and threading.active_count() > 1):
        return None
    for f in (sys.stdout, sys.stderr):  # nothing buffered is written twice
        try:
            f.flush()
        except (OSError, ValueError, AttributeError):
            pass
    parent = os.getpid()
    r_in, w_in = os.pipe()
    r_out, w_out = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        for fd in (r_in, w_in, r_out, w_out):
            os.close(fd)
        return None
    if pid == 0:  # the child: draw, and leave without running the parent's cleanup
        code = 1
        try:
            os.close(w_in)
            os.close(r_out)
            code = main(os.fdopen(r_in, "rb"), os.fdopen(w_out, "wb"), parent)
        except BaseException:  # noqa: BLE001 - shown, as python -m would; the parent draws
            import traceback
            traceback.print_exc()
        finally:
            os._exit(code)
    os.close(r_in)
    os.close(w_out)
    return _Forked(pid, os.fdopen(w_in, "wb"), os.fdopen(r_out, "rb"))


class FigureWorker:
    """Handle on the drawing process (see the module docstring)."""

    def __init__(self, proc: subprocess.Popen):
        self._proc = proc
        self._pending: list = []   # (figures dict, args) of bags sent and not yet collected
        self._broken = proc is None
        #: (png, theta threshold) when the next bag is the run's only one: its impacts are
        #: then the summary's, and the worker draws the distributions figure beside the
        #: bag's own figures (a forked child) instead of after them
        self.distributions = None

    @classmethod
    def start(cls) -> "FigureWorker":
        proc = _fork_worker()
        if proc is not None:
            return cls(proc)
        # one BLAS thread: the worker forks (distributions figure) and needs no BLAS pool
        env = dict(os.environ, MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        try:
            # -P: not the current directory first on sys.path (python -m puts it there), so
            # the worker runs this package, not one in the directory evaluate was started in
            proc = subprocess.Popen([sys.executable, "-P", "-m", __name__], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, env=env)
        except OSError:
            proc = None  # no second process: everything is drawn in-process
        return cls(proc)

    def _send(self, msg) -> None:
        if self._broken:
            raise FigureWorkerError("not running")
        try:
            pickle.dump(msg, self._proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._proc.stdin.flush()
        except (OSError, ValueError) as exc:
            self._broken = True
            raise FigureWorkerError(str(exc)) from None

    def _reply(self):
        try:
            return pickle.load(self._proc.stdout)
        except (OSError, EOFError, pickle.UnpicklingError, ValueError) as exc:
            self._broken = True
            raise FigureWorkerError(str(exc) or type(exc).__name__) from None

    def bag(self, *args) -> dict:
        """Draw one bag's figures (``report.plot_bag_figures(*args)``). Returns the dict
        that :meth:`collect` fills with its result (``{"pending": True}`` until then)."""
        figs = {"pending": True}
        self._pending.append((figs, args))
        dist, self.distributions = self.distributions, None
        if dist is not None:
            dist = (args[2], *dist)  # (impacts, png, threshold)
        try:
            self._send(("bag", len(self._pending) - 1, args, dist))
        except FigureWorkerError:
            pass  # drawn in-process at collect()
        return figs

    def collect(self) -> None:
        """Wait for the bags' figures and fill in the dicts :meth:`bag` returned (a bag
        whose figures failed gets none and the reason as ``error``; an OSError, e.g. a full
        disk, is raised)."""
        from .report import plot_bag_figures

        pending, self._pending = self._pending, []
        done: dict = {}
        try:
            self._send(("collect",))
            done = self._reply()
        except FigureWorkerError:
            pass
        for k, (figs, args) in enumerate(pending):
            res = done.get(k)
            if res is None:  # the worker is gone: draw here
                try:
                    res = ("ok", plot_bag_figures(*args))
                except OSError:
                    raise
                except Exception as exc:  # noqa: BLE001 - as the worker reports it
                    res = ("error", _exc_info(exc))
            figs.clear()
            if res[0] == "ok":
                figs.update(res[1])
                continue
            info = res[1]
            if info[0] == "OSError":
                _raise(info)
            figs.update({"mode": args[6], "overview": "", "impacts": {},
                         "error": f"figures not drawn ({info[0]}: {info[1]})"})

    def report(self, summary: dict, outdir: Path) -> Path:
        """``report.write_evaluation_report(summary, outdir)`` in the worker (in-process if
        it is gone); its errors are raised here."""
        try:
            self._send(("report", summary, Path(outdir)))
            res = self._reply()
        except FigureWorkerError:
            from .report import write_evaluation_report
            return write_evaluation_report(summary, outdir)
        if res[0] == "ok":
            return res[1]
        _raise(res[1])

    def close(self) -> None:
        """Stop the worker at once. Nothing is in flight when evaluate closes it normally
        (collect and report wait for their replies); interrupted mid-figure, the worker
        leaves at most a ``*.partial.png``, which evaluate removes (and so would the next run). Killing rather than
        asking it to exit: a worker still starting (an evaluate that failed early, e.g. no
        bags) would otherwise delay the error by its start-up."""
        proc = self._proc
        if proc is None:
            return
        self._proc = None
        self._broken = True
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        for f in (proc.stdin, proc.stdout):
            try:
                f.close()
            except (OSError, ValueError):
                pass  # a broken pipe: nothing left to flush


def _warm_up() -> None:
    """Import Pillow and load the fonts the figures use (raster.py), while the parent
    evaluates."""
    from . import raster
    from PIL import Image, ImageDraw  # noqa: F401 - imported now, not at the first figure
    for pt in (8, 10, 12):
        raster._font(round(pt * 90 / 72 * raster.SUPERSAMPLE))


def _die_with_parent() -> None:
    """Linux: SIGKILL when the evaluating process dies (a killed ``evaluate`` leaves no
    drawing process behind); elsewhere the closed stdin ends the loop."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
    except (OSError, AttributeError):
        pass


def _fork_distributions(report, impacts, png, threshold):
    """Draw the distributions figure in a forked child (beside the parent's drawing of the
    bag's figures: the second core). Returns (pid, distributions_key), or None where fork
    is not available (the report draws it then)."""
    if not hasattr(os, "fork"):
        return None
    key = report.distributions_key(impacts, png, threshold)
    if not impacts:
        return None
    try:
        pid = os.fork()
    except OSError:
        return None
    if pid == 0:  # the child: draw, and leave without running the parent's cleanup
        code = 1
        try:
            _die_with_parent()
            report.plot_distributions(impacts, Path(png), threshold)
            code = 0
        finally:
            os._exit(code)
    return pid, key


def _draw_bag(report, args) -> dict:
    """``report.plot_bag_figures(*args)``, its impact figures shared with a forked child
    when there are two or more (the second core; ``--plot-impacts all`` draws up to 40):
    the child draws every other impact, this process the overview and the others. The
    same files and the same dict (in the impacts' order); what the child did not report
    is drawn here."""
    mode = args[6]
    ids = [s["impact_id"] for s in report.impacts_to_plot(args[2], mode)]
    if len(ids) < 2 or not hasattr(os, "fork"):
        return report.plot_bag_figures(*args)
    mine, theirs = set(ids[1::2]), set(ids[0::2])
    r, w = os.pipe()
    try:
        pid = os.fork()
    except OSError:
        os.close(r)
        os.close(w)
        return report.plot_bag_figures(*args)
    if pid == 0:  # the child
        code = 1
        try:
            os.close(r)
            _die_with_parent()
            part = report.plot_bag_figures(*args, only_impacts=theirs, overview_figure=False)
            data = pickle.dumps(part["impacts"])
            while data:
                data = data[os.write(w, data):]
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    try:
        out = report.plot_bag_figures(*args, only_impacts=mine)
    finally:
        with os.fdopen(r, "rb") as fh:
            data = fh.read()
        status = os.waitpid(pid, 0)[1]
    theirs_drawn = pickle.loads(data) if status == 0 and data else None
    if theirs_drawn is None:  # the child failed: its share here
        theirs_drawn = report.plot_bag_figures(*args, only_impacts=theirs,
                                               overview_figure=False)["impacts"]
    both = {**out["impacts"], **theirs_drawn}
    out["impacts"] = {str(i): both[str(i)] for i in ids if str(i) in both}
    return out


def main(inp=None, out=None, parent: int | None = None) -> int:
    """The drawing loop: messages from ``inp``, replies on ``out`` (stdin and stdout of
    ``python -m``, or the pipes of a forked child); ``parent``: the evaluating process."""
    if inp is None:
        out = sys.stdout.buffer
        sys.stdout = sys.stderr  # replies only on the pipe
        inp = sys.stdin.buffer
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops us (close / kill)
    if parent is None:
        parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent:
        return 0  # the parent is gone already
    # messages are read as they come, by a thread: the parent's pickle.dump of a bag's
    # data (more than a pipe buffer) must not wait until the worker has started or the
    # figure before is drawn
    import queue
    import threading
    inbox: queue.Queue = queue.Queue()

    def read():
        try:
            while True:
                inbox.put(pickle.load(inp))
        except Exception:  # noqa: BLE001 - EOF (the parent closed) or anything unreadable:
            inbox.put(("exit",))  # stop; the parent draws what is left itself

    # numpy and the report module before the reader starts: its pickle.load imports what
    # the messages reference (numpy, report's classes), and two threads importing one
    # package at once can fail ("partially initialized module"; seen once in CI, when the
    # first message came while this thread was still importing numpy)
    from . import report
    threading.Thread(target=read, daemon=True).start()
    _warm_up()
    done: dict = {}
    spec = None  # (pid, distributions_key) of a distributions figure drawn by a child
    while True:
        msg = inbox.get()
        kind = msg[0]
        if kind == "bag":
            _k, key, args, dist = msg
            if dist is not None and spec is None:
                spec = _fork_distributions(report, *dist)
            try:
                done[key] = ("ok", _draw_bag(report, args))
            except Exception as exc:  # noqa: BLE001 - reported to the parent
                done[key] = ("error", _exc_info(exc))
        elif kind == "collect":
            pickle.dump(done, out, protocol=pickle.HIGHEST_PROTOCOL)
            out.flush()
            done = {}
        elif kind == "report":
            drawn = None
            if spec is not None:
                pid, dkey = spec
                spec = None
                try:
                    if os.waitpid(pid, 0)[1] == 0:
                        drawn = dkey
                except ChildProcessError:
                    pass
            try:
                res = ("ok", report.write_evaluation_report(msg[1], msg[2], drawn))
            except Exception as exc:  # noqa: BLE001 - raised in the parent
                res = ("error", _exc_info(exc))
            pickle.dump(res, out, protocol=pickle.HIGHEST_PROTOCOL)
            out.flush()
        else:
            return 0


if __name__ == "__main__":
    sys.exit(main())
