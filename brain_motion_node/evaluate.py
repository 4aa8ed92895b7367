"""Offline evaluation: the node's per-sample pipeline over bags, without DDS.

``evaluate_bag`` reads ``/head/imu`` of one bag in arrival (log-time) order, runs
``pipeline.Pipeline`` exactly as the node does, and writes ``<bag>.mcap`` with
``/brain/state`` and ``/brain/injury_risk`` holding the bytes of the same ``cdr``
functions; the records' log times are the input sample's log time (the time the sample
arrived). Input and output go in bulk (``fastread``, ``fastwrite``: same values, same
bytes, docs/performance.md); ``run_pipeline`` is the per-message form of the same loop.
``evaluate`` does it for a file, a rosbag2 directory or a directory of bags, with
``jobs`` processes, resumable (a bag whose output exists with the same parameter hash is
skipped), and writes ``summary.json`` / ``summary.csv`` / ``report.md``.
"""

from __future__ import annotations

import csv
import gc
import hashlib
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from itertools import chain
from pathlib import Path

import numpy as np

from . import cdr, fastread, fastwrite, kernels
from .bags import (IMU_TOPIC, BagError, ReadReport, bag_name, discover_bags)
from .pipeline import Pipeline, PipelineConfig

SUMMARY_FIELDS = ("bag", "impact_index", "impact_id", "start_time_s", "end_time_s", "complete",
                  "peak_theta_rad", "at_risk", "risk", "bric", "damage", "damage_risk_ais2",
                  "hic15", "peak_angular_velocity_rad_s", "peak_angular_acceleration_rad_s2",
                  "peak_linear_acceleration_m_s2", "samples_in", "samples_rejected")


class EvaluationError(Exception):
    """A bag that gave nothing usable; one line."""


def config_hash(config: PipelineConfig) -> str:
    blob = json.dumps(config.flat(), sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def run_pipeline(messages, config: PipelineConfig, on_state=None, on_risk=None) -> Pipeline:
    """Run the pipeline over raw ``/head/imu`` messages (RawMessage) in the given order."""
    p = Pipeline(config)
    decode = cdr.decode_imu
    process = p.process
    for m in messages:
        try:
            s = decode(m.data)
        except cdr.CdrError:
            p.reject("malformed")
            continue
        states, risks = process(s.stamp_ns, s.frame_id, s.angular_velocity, s.linear_acceleration,
                                s.angular_velocity_covariance, s.linear_acceleration_covariance)
        _emit(m.log_time_ns, states, risks, on_state, on_risk)
    _emit(messages[-1].log_time_ns if messages else 0, *p.finish(), on_state, on_risk)
    return p


def run_columns(cols, config: PipelineConfig):
    """The same as :func:`run_pipeline`, over decoded columns (``fastread.ImuColumns``).

    Returns ``(pipeline, states, state_log_ns, risks)``: every StateRecord in output
    order, their log times (the input sample's; int64 array), and ``(after, log_ns,
    RiskRecord)`` with ``after`` the number of states written before the record (the
    order ``run_pipeline``'s callbacks see: a sample's states, then its risks).
    """
    p = Pipeline(config)
    return (p, *run_piece(p, cols, finish=True))


def run_piece(p: Pipeline, cols, finish: bool, last_log_ns: int = 0):
    """:func:`run_columns` for one piece of a bag read in pieces (streaming): the pipeline
    ``p`` goes on from the piece before; with ``finish`` the end of the stream follows
    the piece (an open impact is closed, at the log time of the piece's last sample, or
    ``last_log_ns`` for an empty piece). ``after`` counts within the piece."""
    process = p.process
    reject = p.reject
    out = []  # per input sample: its states
    app = out.append
    risk_at = []
    # nothing in the loop makes reference cycles; the collector would only walk the
    # growing list of kept records again and again
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for st, fr, g, a, gcov, acov in zip(cols.stamp_ns, cols.frame_id, cols.angular_velocity,
                                            cols.linear_acceleration,
                                            cols.angular_velocity_covariance,
                                            cols.linear_acceleration_covariance):
            if st is None:
                reject("malformed")
                app(())
                continue
            ss, rr = process(st, fr, g, a, gcov, acov)
            app(ss)
            if rr:
                risk_at.append((len(out) - 1, rr))
        lt = cols.log_time_ns
        if finish:
            ss, rr = p.finish()
            app(ss)
            if rr:
                risk_at.append((len(out) - 1, rr))
            log_in = np.append(lt, lt[-1] if len(lt) else last_log_ns).astype(np.int64)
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
    return states, state_log, risks


def _emit(t, states, risks, on_state, on_risk):
    if on_state is not None:
        for st in states:
            on_state(t, st)
    if on_risk is not None:
        for r in risks:
            on_risk(t, r)


def evaluate_bag(bag: Path, outdir: Path, config: PipelineConfig,
                 config_digest: str | None = None, figures: str = "none",
                 piece: int | None = None) -> dict:
    """Evaluate one bag; write ``outdir/<bag>.mcap``; return its summary entry.

    ``config_digest``: :func:`config_hash` of ``config`` if the caller has it already.
    ``figures``: "none", or the report's figures of this bag drawn here, in the worker,
    from the states in memory (no second read of the output bag): "flagged" (an overview
    and the flagged impacts) or "all" (every impact); the entry's ``figures`` lists them.
    ``piece``: samples per piece when streaming (default STREAM_PIECE); 0 reads the bag
    whole (the same results; tests/test_streaming.py).
    """
    name = bag_name(bag)
    report = ReadReport(str(bag))
    gc_was = gc.isenabled()
    gc.disable()  # read, run and write make many small objects and no cycles (run_columns)
    try:
        return _evaluate_bag(bag, outdir, config, name, report,
                             config_digest or config_hash(config), figures, piece)
    finally:
        if gc_was:
            gc.enable()


#: samples per piece when a bag is evaluated as it is read (streaming); memory holds
#: about one piece (input columns, states, encoded output: ~10 MB) whatever the bag's
#: length
STREAM_PIECE = 16384
_NO_COLUMNS = fastread.ImuColumns(np.zeros(0, np.int64), [], [], [], [], [], [], fast=True)


def _evaluate_bag(bag: Path, outdir: Path, config: PipelineConfig, name: str,
                  report: ReadReport, digest: str, figures: str = "none",
                  piece: int | None = None) -> dict:
    piece = STREAM_PIECE if piece is None else piece
    if piece > 0:
        try:
            return _evaluate_streaming(bag, outdir, config, name, report, digest, figures, piece)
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
    p, states, state_log, risks = run_columns(cols, config)
    c = p.counters()
    rejected = {k: v for k, v in c["rejected"].items() if v}
    if c["processed"] == 0:
        # nothing usable: no output bag
        raise EvaluationError(
            f"{bag}: no usable sample on {IMU_TOPIC}: {c['samples_in']} read, all rejected "
            f"({', '.join(f'{k} {v}' for k, v in sorted(rejected.items()))})"
            + (f"; {'; '.join(notes)}" if notes else ""))
    fastwrite.write_evaluation(out_path, frame, p.model_name, states, state_log, risks)
    impacts = [asdict(s) for s in p.impacts]
    figs = None
    if figures != "none":
        figs = plot_bag(states, risks, impacts, outdir / "figures", name,
                        config.theta_threshold_rad, figures)
    entry = {
        "bag": name,
        "path": str(bag),
        "input_id": _input_id(bag),
        "output": str(out_path),
        "config_hash": digest,
        "model": p.model_name,
        "samples_in": c["samples_in"],
        "processed": c["processed"],
        "samples_rejected": rejected,
        "events": c["events"],
        "estimator": c["estimator"],
        "read_complete": report.complete,
        "notes": notes,
        "impacts": impacts,
    }
    if figs is not None:
        entry["figures"] = figs
    return entry


def _evaluate_streaming(bag: Path, outdir: Path, config: PipelineConfig, name: str,
                        report: ReadReport, digest: str, figures: str, piece: int) -> dict:
    """:func:`_evaluate_bag` reading, running and writing piece by piece (the same
    numbers and the same output file as the whole-bag path; tests/test_streaming.py).
    Raises fastread.NotStreamable before anything is kept when the bag needs the
    whole-bag reader."""
    from .report import FigureData
    out_path = outdir / f"{name}.mcap"
    p = Pipeline(config)
    writer = None
    figs_data = FigureData() if figures != "none" else None
    n_in = 0
    last_log = 0
    try:
        def out(states, state_log, risks):
            nonlocal writer
            if writer is None and (states or risks):
                writer = fastwrite.EvaluationWriter(out_path, config.output_frame_id, p.model_name)
            if writer is not None:
                writer.add(states, state_log, risks)
            if figs_data is not None:
                figs_data.add(states, risks)

        # one piece in memory at a time (no look-ahead): the end of the stream is its own
        # step after the last piece, at the last sample's log time, as run_columns does it
        for cols in fastread.iter_imu(bag, report, piece=piece):
            n_in += len(cols)
            out(*run_piece(p, cols, finish=False))
            last_log = int(cols.log_time_ns[-1])
            del cols
        if n_in == 0:  # no message: the whole-bag path says why, in its words
            raise fastread.NotStreamable("no message on the topic")
        out(*run_piece(p, _NO_COLUMNS, finish=True, last_log_ns=last_log))
        c = p.counters()
        notes = report.notes()
        if c["processed"] == 0:
            raise EvaluationError(
                f"{bag}: no usable sample on {IMU_TOPIC}: {c['samples_in']} read, all rejected "
                f"({', '.join(f'{k} {v}' for k, v in sorted({k: v for k, v in c['rejected'].items() if v}.items()))})"
                + (f"; {'; '.join(notes)}" if notes else ""))
        if writer is None:
            writer = fastwrite.EvaluationWriter(out_path, config.output_frame_id, p.model_name)
        writer.close()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    impacts = [asdict(s) for s in p.impacts]
    entry = _entry(bag, name, out_path, digest, p, report)
    if figs_data is not None:
        from .report import plot_bag_figures
        arr, rd = figs_data.arrays()
        entry["figures"] = plot_bag_figures(arr, rd, impacts, outdir / "figures", name,
                                            config.theta_threshold_rad, figures,
                                            overview=figs_data.overview())
    return entry


def _entry(bag, name, out_path, digest, p, report) -> dict:
    c = p.counters()
    return {
        "bag": name,
        "path": str(bag),
        "input_id": _input_id(bag),
        "output": str(out_path),
        "config_hash": digest,
        "model": p.model_name,
        "samples_in": c["samples_in"],
        "processed": c["processed"],
        "samples_rejected": {k: v for k, v in c["rejected"].items() if v},
        "events": c["events"],
        "estimator": c["estimator"],
        "read_complete": report.complete,
        "notes": report.notes(),
        "impacts": [asdict(s) for s in p.impacts],
    }


from .report import state_arrays  # noqa: E402 (re-exported: the figures' arrays)


def plot_bag(states, risks, impacts, fig_dir: Path, name: str, theta_threshold: float,
             mode: str) -> dict:
    """The report figures of one evaluated bag, from its output in memory."""
    from .report import plot_bag_figures
    arr = state_arrays(states)
    rd = [{"stamp_ns": r.stamp_ns, "risk": r.risk, "at_risk": r.at_risk, "impact_id": r.impact_id}
          for _a, _t, r in risks]
    return plot_bag_figures(arr, rd, impacts, fig_dir, name, theta_threshold, mode)


_CONFIGS: dict = {}  # per process: the flat parameters as JSON -> (PipelineConfig, hash)


def _config_for(flat: dict) -> tuple:
    """The worker's config for ``flat``, built once per process (not once per bag)."""
    key = json.dumps(flat, sort_keys=True, default=str)
    hit = _CONFIGS.get(key)
    if hit is None:
        config = PipelineConfig.from_flat(flat)
        hit = _CONFIGS[key] = (config, config_hash(config))
    return hit


def _worker(args):
    bag, outdir, flat, figures = args
    config, digest = _config_for(flat)
    try:
        return evaluate_bag(Path(bag), Path(outdir), config, digest, figures)
    except (EvaluationError, BagError) as exc:
        return {"bag": bag_name(Path(bag)), "path": str(bag), "error": str(exc)}
    except OSError as exc:
        return {"bag": bag_name(Path(bag)), "path": str(bag),
                "error": f"{bag}: {exc.strerror or exc} ({getattr(exc, 'filename', '') or outdir})"}
    except Exception as exc:  # noqa: BLE001 - one bad bag must not stop the others
        return {"bag": bag_name(Path(bag)), "path": str(bag),
                "error": f"{bag}: internal error ({type(exc).__name__}: "
                         f"{(str(exc).splitlines() or [''])[0]}); please report it"}


def _input_id(bag: Path) -> list:
    """Size and modification time of a bag's files: a changed input is evaluated again."""
    from .bags import resolve_bag_files
    try:
        return [[f.name, f.stat().st_size, f.stat().st_mtime_ns] for f in resolve_bag_files(bag)]
    except (BagError, OSError):
        return []


def _inside(p: Path, d: Path) -> bool:
    """``p`` is ``d`` or below it (both resolved)."""
    return p == d or d in p.parents


#: temporary names the writers of this module use (renamed over the target when complete)
_PARTIAL_GLOBS = ("*.mcap.partial", "summary.json.partial", "summary.csv.partial",
                  "evaluated.json.partial", "evaluated.jsonl.partial", "report.md.partial")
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
             plot_impacts: str = "flagged") -> dict:
    """Evaluate every bag under ``path`` into ``outdir``. Returns the summary dict.

    ``report``: write report.md with figures drawn by the workers (an overview per bag,
    the impacts of ``plot_impacts``: "flagged" (default) or "all")."""
    if plot_impacts not in ("flagged", "all"):
        raise ValueError(f"plot_impacts must be 'flagged' or 'all', got {plot_impacts!r}")
    figures = plot_impacts if report else "none"
    config = config or PipelineConfig()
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
    for b in bags:
        if Path(resolved[b]) in ((out_r / f"{bag_name(Path(b))}.mcap"), out_r):
            raise BagError(f"{outdir}: output would overwrite the input bag {b}")
    out.mkdir(parents=True, exist_ok=True)
    # a run killed part-way may have left temporary files; every one is rewritten below or
    # belongs to a bag evaluated again, so drop them first (a rerun completes the run)
    for pattern in _PARTIAL_GLOBS:
        for stale in out.glob(pattern):
            stale.unlink(missing_ok=True)
    h = config_hash(config)
    done = _read_journal(out) if resume else {}
    results: dict[str, dict] = {}
    todo = []
    for b in bags:
        key = resolved[b]
        prev = done.get(key)
        if prev and prev.get("config_hash") == h and Path(prev.get("output", "")).exists() \
                and prev.get("input_id") == _input_id(Path(b)):
            results[key] = prev
        else:
            todo.append(b)
    skipped = len(bags) - len(todo)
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
            journal.write(json.dumps({"key": key, "result": res}, default=float) + "\n")
            journal.flush()
        finished += 1
        if progress:
            progress(finished, total, res["bag"] + (" (error)" if "error" in res else ""))

    try:
        if jobs > 1 and len(todo) > 1:
            with ProcessPoolExecutor(max_workers=jobs) as ex:
                for b, res in zip(todo, ex.map(_worker, [(str(b), str(out), flat, figures) for b in todo])):
                    _store(resolved[b], res)
        else:
            for b in todo:
                _store(resolved[b], _worker((str(b), str(out), flat, figures)))
    finally:
        journal.close()
    # compact the journal to one line per bag (resumed runs append to it)
    _atomic_write(out / JOURNAL, "".join(json.dumps({"key": k, "result": v}, default=float) + "\n"
                                         for k, v in done.items()))
    (out / "evaluated.json").unlink(missing_ok=True)  # the resume state of older versions

    ordered = [results[resolved[b]] for b in bags]
    summary = {
        "config_hash": h,
        "parameters": {k: v for k, v in flat.items()},
        "bags": ordered,
        "impacts": [
            {**imp_entry(r, i, s)} for r in ordered if "error" not in r
            for i, s in enumerate(r["impacts"])
        ],
        "skipped_already_evaluated": skipped,
        "plot_impacts": plot_impacts if report else "none",
        # the numbers do not depend on it (the builds agree bit for bit); the speed does
        "kernels": kernels.describe(),
    }
    _atomic_write(out / "summary.json", json.dumps(summary, indent=1, default=float))
    _write_csv(out / "summary.csv", summary["impacts"])
    if report:
        from .report import write_evaluation_report
        write_evaluation_report(summary, out)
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
        "samples_in": r["samples_in"], "samples_rejected": r["samples_rejected"],
    }


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text)
    os.replace(tmp, path)


def _write_csv(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, dict) else v) for k, v in r.items()})
    os.replace(tmp, path)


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
