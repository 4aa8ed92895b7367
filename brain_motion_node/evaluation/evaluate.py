"""Offline evaluation: the node's per-sample pipeline over bags, without DDS.

``evaluate_bag`` reads ``/head/imu`` of one bag in arrival (log-time) order, runs
``pipeline.Pipeline`` exactly as the node does, and writes ``<bag>.mcap`` with
``/brain/state`` and ``/brain/injury_risk`` holding the bytes of the same ``cdr``
functions, and ``/diagnostics`` with the node's statuses (``diagnostics.build_statuses``)
every ``diagnostics_period_s`` of bag time; the records' log times are the input
sample's log time (the time the sample arrived). Input and output go in bulk, piece by
piece (streaming: ``fastread.iter_imu``, :func:`run_piece`, ``fastwrite.EvaluationWriter``;
memory does not grow with the bag's length; same values, same bytes as the whole-bag path,
docs/performance.md); ``run_pipeline`` is the per-message form of the same loop. The
report's figures are drawn in the worker that evaluated the bag.
``evaluate`` does it for a file, a rosbag2 directory or a directory of bags, with
``jobs`` processes, resumable (a bag whose output exists with the same parameter hash is
skipped), and writes ``summary.json`` / ``summary.csv`` / ``report.md``.
"""

from __future__ import annotations

import csv
import errno
import gc
import hashlib
import json
import sys
from dataclasses import asdict
from itertools import chain
from pathlib import Path

import numpy as np

from ..io import cdr, fastread, fastwrite
from ..io.atomic import atomic_file, write_text_atomic
from ..core import kernels
from ..io.bags import IMU_TOPIC, BagError, ReadReport, bag_name, discover_bags
from ..core.offline_metrics import FILTER_CLASSES
from ..core.diagnostics import OfflineDiagnostics
from ..ros.node_params import NODE_PARAMS
from ..core.pipeline import Pipeline, PipelineConfig

#: the node's /diagnostics period (s), used in bag time by the offline evaluation
DIAGNOSTICS_PERIOD_S = NODE_PARAMS["diagnostics_period_s"][0]

SUMMARY_FIELDS = ("bag", "impact_index", "impact_id", "start_time_s", "end_time_s", "complete",
                  "peak_theta_rad", "peak_theta_coronal_rad", "peak_theta_axial_rad",
                  "peak_theta_combined_rad", "dominant_plane",
                  "at_risk", "risk", "bric", "damage", "damage_risk_ais2",
                  "hic15", "peak_angular_velocity_rad_s", "peak_angular_acceleration_rad_s2",
                  "peak_linear_acceleration_m_s2", "offline_bric", "offline_damage",
                  "offline_hic15", "offline_filter_classes", "gyro_clipped_samples",
                  "reconstructed_peak_omega_xyz_rad_s", "reconstructed_peak_sigma_xyz_rad_s",
                  "samples_in", "samples_rejected")


class EvaluationError(Exception):
    """A bag that gave nothing usable; one line."""


def config_hash(config: PipelineConfig,
                diagnostics_period_s: float = DIAGNOSTICS_PERIOD_S) -> str:
    """Hash of what the output depends on: the pipeline parameters and the /diagnostics
    period (an output of other parameters, or of an older version, is not resumed)."""
    blob = json.dumps({**config.flat(), "diagnostics_period_s": float(diagnostics_period_s),
                       "output_version": 2}, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def run_pipeline(messages, config: PipelineConfig, on_state=None, on_risk=None,
                 on_diagnostics=None, diagnostics_period_s: float = DIAGNOSTICS_PERIOD_S
                 ) -> Pipeline:
    """Run the pipeline over raw ``/head/imu`` messages (RawMessage) in the given order.

    ``on_diagnostics(log_ns, bytes)`` gets the ``/diagnostics`` DiagnosticArrays
    (``diagnostics.OfflineDiagnostics``: the node's statuses at its period in bag time).
    """
    p = Pipeline(config)
    diag = _offline_diagnostics(p, config, diagnostics_period_s)
    decode = cdr.decode_imu
    process = p.process
    for m in messages:
        if diag.due(m.log_time_ns) and on_diagnostics is not None:
            on_diagnostics(m.log_time_ns, diag.emit(m.log_time_ns, p))
        try:
            s = decode(m.data)
        except cdr.CdrError:
            p.reject("malformed")
            continue
        diag.gaps.add(s.stamp_ns)
        states, risks = process(s.stamp_ns, s.frame_id, s.angular_velocity, s.linear_acceleration,
                                s.angular_velocity_covariance, s.linear_acceleration_covariance)
        _emit(m.log_time_ns, states, risks, on_state, on_risk)
    t_end = messages[-1].log_time_ns if messages else 0
    _emit(t_end, *p.finish(), on_state, on_risk)
    if on_diagnostics is not None and messages:
        on_diagnostics(t_end, diag.emit(t_end, p))
    return p


def _offline_diagnostics(p: Pipeline, config: PipelineConfig, period_s: float):
    return OfflineDiagnostics(period_s, p.model_name, config.sensor_frame_id or "imu",
                              config.segmenter.gap_s)


def run_columns(cols, config: PipelineConfig, diagnostics: list | None = None,
                diagnostics_period_s: float = DIAGNOSTICS_PERIOD_S, record_series: bool = True,
                fast: bool | None = None):
    """The same as :func:`run_pipeline`, over decoded columns (``fastread.ImuColumns``).

    Returns ``(pipeline, states, state_log_ns, risks)``: every StateRecord in output
    order, their log times (the input sample's; int64 array), and ``(after, log_ns,
    RiskRecord)`` with ``after`` the number of states written before the record (the
    order ``run_pipeline``'s callbacks see: a sample's states, then its risks).
    ``diagnostics``: if a list, gets ``(after, log_ns, bytes, risks_before)`` per
    ``/diagnostics`` record (``risks_before``: risk records written before it).
    ``record_series``: the impacts also get the offline metrics on the filter classes of
    their definitions (offline_metrics.py; the states and risks do not change).
    ``fast``: :class:`Pipeline`'s (None: the common case in the compiled kernel where it
    is compiled; False: every sample through ``process``; the same numbers).
    """
    p = Pipeline(config, record_series=record_series, fast=fast)
    diag = _offline_diagnostics(p, config, diagnostics_period_s)
    return (p, *run_piece(p, cols, finish=True, diag=diag, diagnostics=diagnostics))


def run_piece(p: Pipeline, cols, finish: bool, last_log_ns: int | None = None,
              diag: OfflineDiagnostics | None = None, diagnostics: list | None = None):
    """:func:`run_columns` for one piece of a bag read in pieces (streaming): the pipeline
    ``p`` and the ``/diagnostics`` schedule ``diag`` go on from the piece before; with
    ``finish`` the end of the stream follows the piece (an open impact is closed, and a
    last status written, at the log time of the piece's last sample, or ``last_log_ns``
    (the stream's last sample) for an empty piece). ``after`` and ``risks_before`` count
    within the piece. Returns ``(states, state_log_ns, risks)``; ``diagnostics`` (a list)
    gets this piece's ``/diagnostics`` records (``diag`` None: none are made)."""
    process = p.process
    reject = p.reject
    out = []  # per input sample: its states
    app = out.append
    risk_at = []
    if diag is None:
        due = gap = None
    else:
        due, gap = diag.due, diag.gaps.add
    diag_at = []  # (input index, log ns, bytes, risks before)
    n_risk = 0
    lt = cols.log_time_ns
    # nothing in the loop makes reference cycles; the collector would only walk the
    # growing list of kept records again and again
    gc_was = gc.isenabled()
    gc.disable()
    try:
        stamps, frames, gyros, accels = (cols.stamp_ns, cols.frame_id, cols.angular_velocity,
                                         cols.linear_acceleration)
        gcovs, acovs = cols.angular_velocity_covariance, cols.linear_acceleration_covariance
        n = len(stamps)
        # the common case in the compiled kernel (Pipeline.process_common: the same numbers)
        fast = p.process_common if p.fast else None
        lt_list = lt.tolist() if due is not None else None
        i = 0
        while i < n:
            if fast is not None:
                nxt = None if due is None else diag.next_ns
                j = fast(stamps, frames, gyros, accels, gcovs, i, n, out, lt_list, nxt,
                         due is None or nxt is not None)
                if j > i:
                    if gap is not None:
                        diag.gaps.add_run(stamps, i, j)
                    i = j
                    if i >= n:
                        break
            st = stamps[i]
            if due is not None:
                lt_i = lt_list[i]
                if due(lt_i):
                    diag_at.append((len(out), lt_i, diag.emit(lt_i, p), n_risk))
            if st is None:
                reject("malformed")
                app(())
                i += 1
                continue
            if gap is not None:
                gap(st)
            ss, rr = process(st, frames[i], gyros[i], accels[i], gcovs[i], acovs[i])
            app(ss)
            if rr:
                risk_at.append((len(out) - 1, rr))
                n_risk += len(rr)
            i += 1
        if finish:
            ss, rr = p.finish()
            app(ss)
            if rr:
                risk_at.append((len(out) - 1, rr))
                n_risk += len(rr)
            t_end = int(lt[-1]) if len(lt) else last_log_ns
            if diag is not None and t_end is not None:
                # the node's shutdown status (not for a stream without any sample)
                diag_at.append((len(out), t_end, diag.emit(t_end, p), n_risk))
            log_in = np.append(lt, t_end if t_end is not None else 0).astype(np.int64)
        else:
            log_in = np.asarray(lt, dtype=np.int64)
    finally:
        if gc_was:
            gc.enable()
    counts = np.fromiter(map(len, out), dtype=np.int64, count=len(out))
    state_log = np.repeat(log_in, counts)
    states = list(chain.from_iterable(out))
    cum = np.cumsum(counts)
    risks = [(int(cum[k]), int(log_in[k]), r) for k, rr in risk_at for r in rr]
    if diagnostics is not None:
        # a status before input sample k follows the states of the samples before it
        diagnostics.extend((int(cum[k - 1]) if k else 0, t, b, nr) for k, t, b, nr in diag_at)
    return states, state_log, risks


def _emit(t, states, risks, on_state, on_risk):
    if on_state is not None:
        for st in states:
            on_state(t, st)
    if on_risk is not None:
        for r in risks:
            on_risk(t, r)


def evaluate_bag(bag: Path, outdir: Path, config: PipelineConfig,
                 config_digest: str | None = None,
                 diagnostics_period_s: float = DIAGNOSTICS_PERIOD_S, name: str | None = None,
                 figures: str = "none", piece: int | None = None, drawer=None) -> dict:
    """Evaluate one bag; write ``outdir/<name>.mcap``; return its summary entry.

    ``config_digest``: :func:`config_hash` of ``config`` if the caller has it already.
    ``name``: the output name (:func:`output_names`; default the bag's own name).
    ``figures``: "none", or the report's figures of this bag drawn here, in the worker,
    from the states in memory (no second read of the output bag): "flagged" (an overview
    and the flagged impacts) or "all" (every impact); the entry's ``figures`` lists them.
    ``piece``: samples per piece when streaming (default STREAM_PIECE); 0 reads the bag
    whole (the same results and output bytes; tests/test_streaming.py).
    ``drawer``: a ``figure_worker.FigureWorker`` that draws the figures in its process
    (``entry["figures"]`` is then set by its ``collect()``); None: drawn here.
    """
    name = name or bag_name(bag)
    report = ReadReport(str(bag))
    gc_was = gc.isenabled()
    gc.disable()  # read, run and write make many small objects and no cycles (run_columns)
    try:
        return _evaluate_bag(bag, outdir, config, name, report,
                             config_digest or config_hash(config, diagnostics_period_s),
                             diagnostics_period_s, figures, piece, drawer)
    finally:
        if gc_was:
            gc.enable()


#: samples per piece when a bag is evaluated as it is read (streaming); memory holds
#: about one piece (input columns, states, encoded output: ~10 MB) whatever the bag's
#: length
STREAM_PIECE = 16384
_NO_COLUMNS = fastread.ImuColumns(np.zeros(0, np.int64), [], [], [], [], [], [], fast=True)


def _no_usable(bag, c: dict, notes: list) -> EvaluationError:
    rejected = {k: v for k, v in c["rejected"].items() if v}
    return EvaluationError(
        f"{bag}: no usable sample on {IMU_TOPIC}: {c['samples_in']} read, all rejected "
        f"({', '.join(f'{k} {v}' for k, v in sorted(rejected.items()))})"
        + (f"; {'; '.join(notes)}" if notes else ""))


def _evaluate_bag(bag: Path, outdir: Path, config: PipelineConfig, name: str,
                  report: ReadReport, digest: str, diagnostics_period_s: float,
                  figures: str = "none", piece: int | None = None, drawer=None) -> dict:
    piece = STREAM_PIECE if piece is None else piece
    if piece > 0:
        try:
            return _evaluate_streaming(bag, outdir, config, name, report, digest,
                                       diagnostics_period_s, figures, piece, drawer)
        except fastread.NotStreamable:
            report.__init__(report.path)  # start again: the whole-bag reader fills it
    cols = fastread.read_imu(bag, report)  # arrival (log-time) order, as the node sees it
    notes = report.notes()
    if not len(cols):
        why = "; ".join(notes)
        raise EvaluationError(f"{bag}: no sensor_msgs/msg/Imu message on {IMU_TOPIC}"
                              + (f" ({why})" if why else ""))
    out_path = outdir / f"{name}.mcap"
    frame = config.output_frame_id
    # the node's per-sample code over every sample; the output is written in bulk
    # (fastwrite: the bytes cdr.encode_brain_state / encode_injury_risk give, in the order
    # run_pipeline's callbacks would write them)
    diags: list = []
    p, states, state_log, risks = run_columns(cols, config, diags, diagnostics_period_s)
    c = p.counters()
    if c["processed"] == 0:
        raise _no_usable(bag, c, notes)  # nothing usable: no output bag
    n_written = fastwrite.write_evaluation(out_path, frame, p.model_name, states, state_log, risks,
                                           diagnostics=diags)
    entry = _entry(bag, name, out_path, n_written, digest, p, report)
    if figures != "none":
        entry["figures"] = plot_bag(states, risks, entry["impacts"], outdir / "figures", name,
                                    config.theta_threshold_rad, figures, drawer)
    return entry


def _evaluate_streaming(bag: Path, outdir: Path, config: PipelineConfig, name: str,
                        report: ReadReport, digest: str, diagnostics_period_s: float,
                        figures: str, piece: int, drawer=None) -> dict:
    """:func:`_evaluate_bag` reading, running and writing piece by piece (the same
    numbers, offline metrics and /diagnostics, and the same output file as the whole-bag
    path; tests/test_streaming.py). Raises fastread.NotStreamable before anything is kept
    when the bag needs the whole-bag reader."""
    from .report import FigureData
    out_path = outdir / f"{name}.mcap"
    p = Pipeline(config, record_series=True)
    diag = _offline_diagnostics(p, config, diagnostics_period_s)
    writer = None
    figs_data = FigureData() if figures != "none" else None
    n_in = 0
    last_log = None
    try:
        def out(states, state_log, risks, diags):
            nonlocal writer
            if writer is None and (states or risks or diags):
                writer = fastwrite.EvaluationWriter(out_path, config.output_frame_id, p.model_name)
            # the states as columns once, for the output bag and the figures
            columns = fastwrite.state_columns(states) if states else None
            if writer is not None:
                writer.add(states, state_log, risks, diags, columns=columns)
            if figs_data is not None:
                figs_data.add(states, risks, columns=columns)

        # one piece in memory at a time (no look-ahead): the end of the stream is its own
        # step after the last piece, at the last sample's log time, as run_columns does it
        for cols in fastread.iter_imu(bag, report, piece=piece):
            n_in += len(cols)
            diags: list = []
            out(*run_piece(p, cols, finish=False, diag=diag, diagnostics=diags), diags)
            last_log = int(cols.log_time_ns[-1])
            del cols
        if n_in == 0:  # no message: the whole-bag path says why, in its words
            raise fastread.NotStreamable("no message on the topic")
        diags = []
        out(*run_piece(p, _NO_COLUMNS, finish=True, last_log_ns=last_log, diag=diag,
                       diagnostics=diags), diags)
        c = p.counters()
        if c["processed"] == 0:
            raise _no_usable(bag, c, report.notes())
        figs = None
        if figs_data is not None:
            arr, rd = figs_data.arrays()
            fig_args = (arr, rd, [asdict(s) for s in p.impacts], outdir / "figures", name,
                        config.theta_threshold_rad, figures, figs_data.overview())
            if drawer is not None:
                # drawn in the worker's process from now on, while the output bag is closed
                # and synced; its collect() fills ``figs`` in
                figs = drawer.bag(*fig_args)
        n_written = writer.close()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    entry = _entry(bag, name, out_path, n_written, digest, p, report)
    if figs_data is not None:
        if figs is None:
            from .report import plot_bag_figures
            figs = plot_bag_figures(*fig_args)
        entry["figures"] = figs
    return entry


def _entry(bag, name, out_path, n_written, digest, p, report) -> dict:
    """A bag's summary entry (the same from the whole-bag and the streaming path)."""
    c = p.counters()
    notes = report.notes()
    note = p.second_source_note()
    if note:
        notes = notes + [note]
    return {
        "bag": name,
        "path": str(bag),
        "input_id": _input_id(bag),
        "output": str(out_path),
        "output_messages": n_written,
        "output_bytes": out_path.stat().st_size,
        "config_hash": digest,
        "model": p.model_name,
        "samples_in": c["samples_in"],
        "processed": c["processed"],
        "samples_rejected": {k: v for k, v in c["rejected"].items() if v},
        "events": c["events"],
        "estimator": c["estimator"],
        "sources": c["sources"],
        "read_complete": report.complete,
        "notes": notes,
        "impacts": [asdict(s) for s in p.impacts],
    }


from .report import state_arrays  # noqa: E402 (re-exported: the figures' arrays)


def plot_bag(states, risks, impacts, fig_dir: Path, name: str, theta_threshold: float,
             mode: str, drawer=None) -> dict:
    """The report figures of one evaluated bag, from its output in memory (with a
    ``drawer``: sent to it; the dict returned is filled in by its collect())."""
    from .report import plot_bag_figures
    arr = state_arrays(states)
    rd = [{"stamp_ns": r.stamp_ns, "risk": r.risk, "at_risk": r.at_risk, "impact_id": r.impact_id}
          for _a, _t, r in risks]
    if drawer is not None:
        return drawer.bag(arr, rd, impacts, fig_dir, name, theta_threshold, mode, None)
    return plot_bag_figures(arr, rd, impacts, fig_dir, name, theta_threshold, mode)


_CONFIGS: dict = {}  # per process: the flat parameters as JSON -> (PipelineConfig, hash)


def _config_for(flat: dict, period_s: float) -> tuple:
    """The worker's config for ``flat``, built once per process (not once per bag)."""
    key = json.dumps([flat, period_s], sort_keys=True, default=str)
    hit = _CONFIGS.get(key)
    if hit is None:
        config = PipelineConfig.from_flat(flat)
        hit = _CONFIGS[key] = (config, config_hash(config, period_s))
    return hit


def _worker(args, drawer=None):
    bag, outdir, flat, period_s, name, figures = args
    config, digest = _config_for(flat, period_s)
    try:
        return evaluate_bag(Path(bag), Path(outdir), config, digest, period_s, name, figures,
                            drawer=drawer)
    except (EvaluationError, BagError) as exc:
        return {"bag": name, "path": str(bag), "error": str(exc)}
    except OSError as exc:
        if exc.errno in _FATAL_ERRNOS or exc.errno in (errno.EACCES, errno.EPERM) and \
                _inside(Path(str(exc.filename or "")).absolute(), Path(outdir).absolute()):
            raise  # the output cannot be written at all: the run stops with one line
        return {"bag": name, "path": str(bag),
                "error": f"{bag}: {exc.strerror or exc} ({getattr(exc, 'filename', '') or outdir})"}
    except Exception as exc:  # noqa: BLE001 - one bad bag must not stop the others
        return {"bag": name, "path": str(bag),
                "error": f"{bag}: internal error ({type(exc).__name__}: "
                         f"{(str(exc).splitlines() or [''])[0]}); please report it"}


#: errors of the output side that no later bag can escape (disk full, read-only, quota)
_FATAL_ERRNOS = (errno.ENOSPC, errno.EROFS, errno.EDQUOT)


def _worker_signals() -> None:
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def output_names(bags: list) -> dict:
    """A distinct output name per bag: its own name (``a.mcap`` -> ``a``, rosbag2 dir ``a/``
    -> ``a``) where that is unique; where two bags share one, each gets its kind appended
    (``a.mcap`` -> ``a.mcap``, dir ``a/`` -> ``a.rosbag2``), then ``-2``, ``-3`` ... if still
    taken, so no result ever overwrites another's."""
    base = {b: bag_name(Path(b)) for b in bags}
    count: dict = {}
    for n in base.values():
        count[n] = count.get(n, 0) + 1
    out, used = {}, set()
    for b in bags:
        n = base[b]
        if count[n] > 1:
            n = f"{n}.mcap" if Path(b).is_file() else f"{n}.rosbag2"
        cand, k = n, 1
        while cand in used:
            k += 1
            cand = f"{n}-{k}"
        used.add(cand)
        out[b] = cand
    return out


def output_complete(entry: dict) -> str:
    """'' if the output bag of a journal entry is complete, else why not: it exists, has
    the recorded size, its MCAP footer and summary read back, and its statistics count the
    messages recorded when it was written."""
    path = Path(entry.get("output", ""))
    try:
        size = path.stat().st_size
    except OSError:
        return "missing"
    want_size, want_n = entry.get("output_bytes"), entry.get("output_messages")
    if want_size is None or want_n is None:
        return "written by an older version (no size and message count in the journal)"
    if size != want_size:
        return f"{size} bytes, {want_size} were written"
    try:
        from mcap.reader import make_reader
        with open(path, "rb") as fh:
            summary = make_reader(fh).get_summary()
    except Exception as exc:  # noqa: BLE001 - any damage means: evaluate again
        return f"unreadable ({type(exc).__name__})"
    if summary is None or summary.statistics is None:
        return "no summary section"
    if summary.statistics.message_count != want_n:
        return f"{summary.statistics.message_count} messages, {want_n} were written"
    return ""


def _input_id(bag: Path) -> list:
    """Size and modification time of a bag's files: a changed input is evaluated again."""
    from ..io.bags import resolve_bag_files
    try:
        return [[f.name, f.stat().st_size, f.stat().st_mtime_ns] for f in resolve_bag_files(bag)]
    except (BagError, OSError):
        return []


def _inside(p: Path, d: Path) -> bool:
    """``p`` is ``d`` or below it (both resolved)."""
    return p == d or d in p.parents


#: temporary names the writers of this module use (renamed over the target when complete)
_PARTIAL_GLOBS = ("*.mcap.partial", "summary.json.partial", "summary.csv.partial",
                  "evaluated.json.partial", "evaluated.jsonl.partial", "report.md.partial",
                  "figures/*.partial.png")
#: the resume state in the output directory: one JSON line per evaluated bag
JOURNAL = "evaluated.jsonl"


def _read_journal(out: Path) -> dict:
    """Bags already evaluated into ``out``: resolved input path -> its summary entry.

    Later lines win; a line that does not parse (torn by a kill) is ignored, so its bag is
    evaluated again. The single-file ``evaluated.json`` of older versions is read too.
    """
    done: dict = {}
    legacy = out / "evaluated.json"
    if legacy.exists():
        try:
            old = json.loads(legacy.read_text())
            if isinstance(old, dict):
                done.update(old)
        except (json.JSONDecodeError, OSError, UnicodeDecodeError):
            pass
    try:
        lines = (out / JOURNAL).read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return done
    for line in lines:
        try:
            rec = json.loads(line)
            done[str(rec["key"])] = dict(rec["result"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue
    return done


def evaluate(path: str, outdir: str, config: PipelineConfig | None = None, jobs: int = 1,
             resume: bool = True, progress=None, report: bool = True,
             diagnostics_period_s: float = DIAGNOSTICS_PERIOD_S,
             plot_impacts: str = "flagged") -> dict:
    """Evaluate every bag under ``path`` into ``outdir``. Returns the summary dict.

    ``diagnostics_period_s``: the node parameter of that name; ``/diagnostics`` is
    written into each output bag at this period of bag time.
    ``report``: write report.md with figures drawn by the workers (an overview per bag,
    the impacts of ``plot_impacts``: "flagged" (default) or "all")."""
    if plot_impacts not in ("flagged", "all"):
        raise ValueError(f"plot_impacts must be 'flagged' or 'all', got {plot_impacts!r}")
    figures = plot_impacts if report else "none"
    config = config or PipelineConfig()
    started: list = []  # the figure worker, once started (closed here, whatever happens)
    try:
        return _evaluate(path, outdir, config, jobs, resume, progress, report,
                         diagnostics_period_s, plot_impacts, figures, started)
    except BaseException:
        # stopped (Ctrl-C, an error): the figure worker, killed mid-figure, and its forked
        # children leave their temporary PNGs; once they are gone those are nobody's
        for drawer in started:
            drawer.close()
        if started:
            import time
            for _ in range(2):  # a forked child may still be dying on the first pass
                for stale in Path(outdir).glob("figures/*.partial.png"):
                    stale.unlink(missing_ok=True)
                time.sleep(0.05)
        raise
    finally:
        for drawer in started:
            drawer.close()


def _evaluate(path, outdir, config, jobs, resume, progress, report, diagnostics_period_s,
              plot_impacts, figures, started: list) -> dict:
    bags = discover_bags(path)
    out = Path(outdir)
    if out.exists() and not out.is_dir():
        raise BagError(f"{outdir}: exists and is not a directory (-o takes a directory)")
    out_r = out.resolve()
    # each bag's resolved path, once (a resolve is a few stat calls: it shows on 1000s of bags)
    resolved = {b: str(Path(b).resolve()) for b in bags}
    if Path(path).resolve() != out_r:
        # an output directory inside the input directory holds our outputs, not inputs
        bags = [b for b in bags if not _inside(Path(resolved[b]), out_r)]
        if not bags:
            raise BagError(f"{path}: no bags found outside the output directory {outdir}")
    names = output_names(bags)
    for b in bags:
        if Path(resolved[b]) in ((out_r / f"{names[b]}.mcap"), out_r):
            raise BagError(f"{outdir}: output would overwrite the input bag {b}")
    out.mkdir(parents=True, exist_ok=True)
    # a run killed part-way may have left temporary files; every one is rewritten below or
    # belongs to a bag evaluated again, so drop them first (a rerun completes the run)
    for pattern in _PARTIAL_GLOBS:
        for stale in out.glob(pattern):
            stale.unlink(missing_ok=True)
    drawer = None
    if report:
        # the figures in a second process, started before any bag is read: matplotlib's
        # import and the drawing run beside the evaluation (figure_worker.py)
        from .figure_worker import FigureWorker
        drawer = FigureWorker.start()
        started.append(drawer)
    h = config_hash(config, diagnostics_period_s)
    done = _read_journal(out) if resume else {}
    results: dict[str, dict] = {}
    todo = []
    incomplete = []
    for b in bags:
        key = resolved[b]
        prev = done.get(key)
        if prev and prev.get("config_hash") == h and prev.get("input_id") == _input_id(Path(b)) \
                and Path(prev.get("output", "")) == out / f"{names[b]}.mcap":
            why = output_complete(prev)
            if not why:
                results[key] = prev
                continue
            if why != "missing":
                incomplete.append(f"{prev['output']}: {why}")
        todo.append(b)
    if progress:
        for line in incomplete:
            progress(0, len(bags), f"not complete, evaluated again: {line}")
    skipped = len(bags) - len(todo)
    if drawer is not None and len(bags) == 1 and len(todo) == 1:
        # the only bag: its impacts are the summary's, so the distributions figure can be
        # drawn beside the bag's own figures (figure_worker.py)
        drawer.distributions = (out / "figures" / "distributions.png",
                                float(config.theta_threshold_rad))
    flat = config.flat()
    total = len(bags)
    finished = skipped
    if progress:
        progress(finished, total, f"{skipped} already evaluated" if skipped else "")

    # the resume state: one JSON line per finished bag, appended after its output is in
    # place (rewriting one growing file per bag would make long runs quadratic)
    journal = open(out / JOURNAL, "a" if resume else "w", encoding="utf-8")

    def _store(key, res):
        nonlocal finished
        results[key] = res
        if "error" not in res:
            done[key] = res
            line = res
            if (res.get("figures") or {}).get("pending"):
                # drawn in the figure worker, not yet done: a resumed run draws them again
                line = {k: v for k, v in res.items() if k != "figures"}
            journal.write(json.dumps({"key": key, "result": line}, default=float) + "\n")
            journal.flush()
        finished += 1
        if progress:
            progress(finished, total, res["bag"] + (" (error)" if "error" in res else ""))

    try:
        if jobs > 1 and len(todo) > 1:
            # workers leave SIGINT to this process, which stops them at once (a with-block
            # would first wait for every queued bag)
            # imported here: concurrent.futures and multiprocessing are ~25 ms of every
            # evaluate's start-up, and a single bag (or --jobs 1) never uses them
            from concurrent.futures import ProcessPoolExecutor
            ex = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_signals)
            try:
                for b, res in zip(todo, ex.map(_worker, [(str(b), str(out), flat, diagnostics_period_s,
                                                          names[b], figures)
                                                         for b in todo])):
                    _store(resolved[b], res)
            except BaseException:
                procs = list((getattr(ex, "_processes", None) or {}).values())
                ex.shutdown(wait=False, cancel_futures=True)
                for proc in procs:
                    proc.terminate()
                # a worker stopped while it wrote an output bag or drew a figure leaves
                # its temporary file: once they are gone, none of those is anyone's
                for proc in procs:
                    proc.join(5.0)
                for pattern in _PARTIAL_GLOBS:
                    for stale in out.glob(pattern):
                        stale.unlink(missing_ok=True)
                raise
            ex.shutdown()
        else:
            for b in todo:
                _store(resolved[b], _worker((str(b), str(out), flat, diagnostics_period_s, names[b],
                                             figures), drawer))
        if drawer is not None:
            drawer.collect()  # the figures of the bags above (each entry's "figures")
    finally:
        journal.close()
    # compact the journal to one line per bag (resumed runs append to it)
    write_text_atomic(out / JOURNAL, "".join(json.dumps({"key": k, "result": v}, default=float) + "\n"
                                         for k, v in done.items()))
    (out / "evaluated.json").unlink(missing_ok=True)  # the resume state of older versions

    ordered = [results[resolved[b]] for b in bags]
    summary = {
        "config_hash": h,
        "parameters": {k: v for k, v in flat.items()},
        "diagnostics_period_s": diagnostics_period_s,
        "bags": ordered,
        "impacts": [
            {**imp_entry(r, i, s)} for r in ordered if "error" not in r
            for i, s in enumerate(r["impacts"])
        ],
        "skipped_already_evaluated": skipped,
        # which values are which (issue 13): bric / damage / hic15 are the node's causal
        # online values; offline_* are on the filter classes of the metrics' definitions
        "metric_filter_classes": {
            "online": "causal Kalman filter of the gyro (docs/estimation.md), as the node",
            "offline": dict(FILTER_CLASSES),
        },
        "plot_impacts": plot_impacts if report else "none",
        # the numbers do not depend on it (the builds agree bit for bit); the speed does
        "kernels": kernels.describe(),
    }
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=1, default=float))
    _write_csv(out / "summary.csv", summary["impacts"])
    if report:
        from .report import write_evaluation_report
        try:
            if drawer is not None:
                drawer.report(summary, out)
            else:
                write_evaluation_report(summary, out)
        except OSError as exc:  # disk full, quota: the writers left nothing half-written
            raise OSError(exc.errno, f"writing the report: {exc.strerror or exc} "
                          "(summary.json and the bags are complete; figures and report.md are "
                          "whole or absent)", str(out)) from None
    return summary


def imp_entry(r: dict, index: int, s: dict) -> dict:
    return {
        "bag": r["bag"], "impact_index": index, "impact_id": s["impact_id"],
        "start_time_s": s["start_time_s"], "end_time_s": s["end_time_s"],
        "complete": s["complete"], "peak_theta_rad": s["peak_theta_rad"],
        "at_risk": s["at_risk"], "risk": s["risk"], "bric": s["bric"], "damage": s["damage"],
        "damage_risk_ais2": s["damage_risk_ais2"], "hic15": s["hic15"],
        "peak_angular_velocity_rad_s": s["peak_angular_velocity_rad_s"],
        "peak_angular_acceleration_rad_s2": s["peak_angular_acceleration_rad_s2"],
        "peak_linear_acceleration_m_s2": s["peak_linear_acceleration_m_s2"],
        "peak_theta_coronal_rad": s.get("peak_theta_coronal_rad", 0.0),
        "peak_theta_axial_rad": s.get("peak_theta_axial_rad", 0.0),
        "peak_theta_combined_rad": s.get("peak_theta_combined_rad", 0.0),
        "dominant_plane": s.get("dominant_plane", ""),
        "offline_bric": s.get("offline_bric"), "offline_damage": s.get("offline_damage"),
        "offline_hic15": s.get("offline_hic15"),
        "offline_filter_classes": s.get("offline_filter_classes", {}),
        "gyro_clipped_samples": s.get("gyro_clipped_samples", 0),
        "reconstructed_peak_omega_xyz_rad_s": s.get("reconstructed_peak_omega_xyz_rad_s"),
        "reconstructed_peak_sigma_xyz_rad_s": s.get("reconstructed_peak_sigma_xyz_rad_s"),
        "samples_in": r["samples_in"], "samples_rejected": r["samples_rejected"],
    }


def _write_csv(path: Path, rows: list[dict]) -> None:
    with atomic_file(path, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, (dict, list)) else v) for k, v in r.items()})


def progress_printer(stream=sys.stderr):
    """A progress bar on a terminal, plain lines otherwise."""
    tty = stream.isatty()

    def show(done, total, what):
        if tty:
            n = 30 * done // max(total, 1)
            stream.write(f"\r[{'#' * n}{'.' * (30 - n)}] {done}/{total} {what[:40]:<40}")
            if done == total:
                stream.write("\n")
        else:
            stream.write(f"evaluate: {done}/{total} {what}\n")
        stream.flush()
    return show
