"""``brain-motion``: the command-line tool.

Subcommands::

    brain-motion live BAG -o OUTDIR        the main job: bag -> player -> live node -> recorder -> report
    brain-motion play BAG [--rate R]       publish a bag's input topics with their timing
    brain-motion record OUT.mcap [--topics T ...] [--duration S] [--idle-timeout S]
    brain-motion evaluate BAG_OR_DIR -o OUTDIR [--jobs N] [--params FILE]
    brain-motion simulate KINEMATICS.csv --params PARAMS.yaml [--model nonlinear|linear] -o OUT.csv
    brain-motion import dts|mouthguard-pairs|kinematics-mat|csv FILES... -o OUT
    brain-motion fit BAG_OR_DIR -o OUTDIR         identify the model (or the sensor placement)
    brain-motion diagnose BAG_OR_DIR -o OUTDIR    residual -> missing effect -> before/after

Every error a user can cause (missing file, not an MCAP file, no /head/imu, bad params)
ends with one line ``brain-motion <cmd>: error: ...`` on stderr and exit status 2.
"""

from __future__ import annotations

import os
import signal
import sys

# before numpy: the matrices are small and evaluate, fit and diagnose run their own worker
# processes, so BLAS threads only compete with them (3x slower with two diagnosis
# processes on 2 cores; docs/performance.md, round 12). Set it to override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# Ctrl-C during start-up (the imports below take a while): remember it, and let main()
# stop with its one line, rather than a traceback from inside some import
_EARLY_SIGINT: list = []
if signal.getsignal(signal.SIGINT) is signal.default_int_handler and \
        sys.argv and sys.argv[0].rsplit("/", 1)[-1] in ("brain-motion", "cli.py"):
    signal.signal(signal.SIGINT, lambda signum, frame: _EARLY_SIGINT.append(signum))
_EARLY_HANDLER = signal.getsignal(signal.SIGINT)

import argparse
import errno
import json
import subprocess
import time
from pathlib import Path

from .io.bags import IMU_TOPIC, IMU_TYPE, BagError, ReadReport, read_messages


def _err(cmd: str, msg: str) -> int:
    print(f"brain-motion {cmd}: error: {msg}", file=sys.stderr)
    return 2


def _note(cmd: str, msg: str) -> None:
    print(f"brain-motion {cmd}: note: {msg}", file=sys.stderr)


def load_params_file(path: str | None) -> dict:
    """Validated flat pipeline parameters of a params file (param_check.load_pipeline_params)."""
    from .ros.param_check import load_pipeline_params
    return load_pipeline_params(path)


def _diagnostics_period(params_file: str | None) -> float:
    """The node's ``diagnostics_period_s`` from a params file, read and checked by
    ``param_check`` as the node reads it (evaluate writes /diagnostics at it in bag time)."""
    from .ros.param_check import read_params_file, validate
    _pipe, node = validate(read_params_file(params_file), node=True)
    return float(node["diagnostics_period_s"])


def _config_from(params_file: str | None):
    from .ros.param_check import config_from_file
    return config_from_file(params_file)


# -- evaluate ---------------------------------------------------------------------
def _os_error(exc: OSError) -> str:
    """One line for an output-side OSError (read-only, a file in the way, disk full)."""
    where = exc.filename or ""
    why = exc.strerror or str(exc)
    hint = {errno.ENOSPC: "; nothing half-written was left",
            errno.EDQUOT: "; nothing half-written was left"}.get(exc.errno, "")
    return f"{where}: {why}{hint}" if where else f"{why}{hint}"


#: the ways an output path cannot be written (read-only, permissions, a file in the way,
#: a directory in the way, disk full)
OUTPUT_ERRORS = (PermissionError, NotADirectoryError, IsADirectoryError, FileExistsError,
                 OSError)


def check_output_dir(cmd: str, outdir: str) -> int | None:
    """Create ``outdir`` and check it can be written; an error line (exit 2) if not."""
    d = Path(outdir)
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".brain_motion_write_test.{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except FileExistsError:
        return _err(cmd, f"{outdir}: exists and is not a directory (a file is in the way)")
    except OSError as exc:
        return _err(cmd, f"{outdir}: cannot write the output directory ({_os_error(exc)})")
    return None


def cmd_evaluate(a) -> int:
    from .evaluation.evaluate import evaluate, progress_printer
    try:
        config = _config_from(a.params)
        period = _diagnostics_period(a.params)
    except (ValueError, TypeError) as exc:
        return _err("evaluate", str(exc))
    if Path(a.output).exists() and not Path(a.output).is_dir():
        return _err("evaluate", f"{a.output}: exists and is not a directory (-o takes a directory)")
    try:
        summary = evaluate(a.bags, a.output, config, jobs=a.jobs, resume=not a.no_resume,
                           progress=None if a.quiet else progress_printer(),
                           report=not a.no_report, diagnostics_period_s=period,
                           plot_impacts=a.plot_impacts)
    except BagError as exc:
        return _err("evaluate", str(exc))
    except OSError as exc:
        return _err("evaluate", _os_error(exc))
    usable = [b for b in summary["bags"] if "error" not in b]
    failed = [b for b in summary["bags"] if "error" in b]
    if not usable and len(failed) == 1:
        return _err("evaluate", failed[0]["error"])
    for b in failed:
        print(f"brain-motion evaluate: skipped: {b['error']}", file=sys.stderr)
    for b in usable:
        for note in b.get("notes", []):
            _note("evaluate", f"{b['bag']}: {note}")
    if not usable:
        return _err("evaluate", f"{a.bags}: no usable bag ({len(failed)} skipped, reasons above)")
    for b in usable:
        warn = mostly_rejected(b)
        if warn:
            print(f"brain-motion evaluate: warning: {b['bag']}: {warn}", file=sys.stderr)
    n = len(summary["impacts"])
    k = sum(1 for i in summary["impacts"] if i["at_risk"])
    print(f"evaluated {len(usable)} bag(s), {n} impact(s), {k} at risk -> {a.output}/summary.json"
          + ("" if a.no_report else f", {a.output}/report.md"))
    return 0


def mostly_rejected(counts: dict) -> str:
    """A warning when more than half of the samples were rejected ('' otherwise)."""
    n_in = counts.get("samples_in") or 0
    rej = counts.get("samples_rejected")
    if rej is None:
        rej = {k: v for k, v in (counts.get("rejected") or {}).items() if v}
    n_rej = sum(rej.values())
    if not n_in or 2 * n_rej <= n_in:
        return ""
    return (f"{n_rej} of {n_in} samples rejected ({', '.join(f'{k} {v}' for k, v in sorted(rej.items()))}); "
            f"the results rest on {n_in - n_rej} sample(s)")


# -- play / record ------------------------------------------------------------------
def cmd_play(a) -> int:
    from .ros.rostools import play
    return play(a.bag, a.rate, a.wait, log=lambda s: print(s, file=sys.stderr))


def cmd_record(a) -> int:
    from .ros.rostools import record
    return record(a.output, a.topics, a.duration, a.idle_timeout,
                  log=lambda s: print(s, file=sys.stderr), overwrite=a.overwrite)


# -- live: the main job ---------------------------------------------------------------
def _check_input_bag(cmd: str, bag: str) -> int | None:
    report = ReadReport(bag)
    try:
        n = sum(1 for _ in read_messages(bag, {IMU_TOPIC: IMU_TYPE}, report))
    except BagError as exc:
        return _err(cmd, str(exc))
    for note in report.notes():
        _note(cmd, note)
    if n == 0:
        return _err(cmd, f"{bag}: no sensor_msgs/msg/Imu message on {IMU_TOPIC}")
    return None


def _wait_for_line(proc: subprocess.Popen, prefix: str, timeout: float) -> bool:
    """Read ``proc.stdout`` until a line starting with ``prefix`` (True) or timeout (False)."""
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not sel.select(timeout=0.1):
            if proc.poll() is not None:
                return False
            continue
        line = proc.stdout.readline()
        if not line:
            return False
        if line.startswith(prefix):
            return True
    return False


def _stop(proc: subprocess.Popen, timeout: float = 10.0, sig=signal.SIGINT) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()
    return proc.returncode


class _Terminated(Exception):
    """SIGTERM to ``live``: stop the children, keep what is complete, exit 143."""


def cmd_live(a) -> int:
    from .ros import isolation
    bad = _check_input_bag("live", a.bag)
    if bad is not None:
        return bad
    try:
        config = _config_from(a.params)
    except (ValueError, TypeError) as exc:
        return _err("live", str(exc))
    bad = check_output_dir("live", a.output)
    if bad is not None:
        return bad
    out = Path(a.output)
    name = Path(a.bag).stem if Path(a.bag).is_file() else Path(a.bag).name
    out_bag = out / f"{name}_live.mcap"
    bindir = Path(sys.executable).parent
    lock = None
    if a.domain_id is not None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(a.domain_id))
        print(f"live: on ROS domain {a.domain_id} as asked (--domain-id): NOT isolated, anything "
              "else on that domain shares the samples", file=sys.stderr)
    else:
        # isolated by default: a domain nobody on the host uses, locked for this run
        try:
            user = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
            domain, lock, lock_path = isolation.claim_free_domain(exclude=(user,))
        except (RuntimeError, OSError, ValueError) as exc:
            return _err("live", f"cannot isolate the run: {exc} (give --domain-id N)")
        env = isolation.isolated_env(os.environ, domain)
        print(f"live: isolated on ROS domain {domain} (no UDP socket on this host was bound to "
              f"it; locked for this run by {lock_path}), discovery on this host only "
              "(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, no static peers): nothing else can "
              "send to or take from this run; --domain-id N joins another graph",
              file=sys.stderr)
    # a replay is a new stream: its own restart-state file, started empty
    state_file = out / f"{name}_node.state.json"
    node_cmd = [str(bindir / "brain_motion_node"), "--ros-args"]
    if a.params:
        node_cmd += ["--params-file", a.params]
    node_cmd += ["-p", f"state_file:={state_file}"]

    def _on_term(signum, frame):
        raise _Terminated()

    old_term = signal.signal(signal.SIGTERM, _on_term)
    node = rec = None
    node_log = rec_log = None
    try:
        try:
            state_file.unlink(missing_ok=True)
            node_log = open(out / f"{name}_node.log", "w")
            rec_log = open(out / f"{name}_recorder.log", "w")
        except OSError as exc:
            return _err("live", _os_error(exc))
        print(f"live: starting node and recorder, then playing {a.bag} at rate {a.rate} ...",
              file=sys.stderr)
        # every child dies with this process, even if it is killed with SIGKILL
        # (PR_SET_PDEATHSIG: the node closes its impact, the recorder finalises its bag)
        node = subprocess.Popen(node_cmd, env=env, stdout=node_log, stderr=subprocess.STDOUT,
                                preexec_fn=isolation.die_with_parent)
        rec = subprocess.Popen([str(bindir / "brain-motion"), "record", str(out_bag), "--overwrite"],
                               env=env, stdout=subprocess.PIPE, stderr=rec_log, text=True,
                               preexec_fn=isolation.die_with_parent)
        # the recorder says when it sees the node's publishers; only then play, so that
        # the first impact is not lost to discovery
        if not _wait_for_line(rec, "recording:", a.wait):
            if rec.poll() is not None:
                rec_log.flush()
                last = (Path(rec_log.name).read_text().strip().splitlines() or ["no output"])[-1]
                return _err("live", f"the recorder exited at start-up: {last}")
            _note("live", f"recorder not matched to the node after {a.wait:.0f} s; playing anyway")
        if node.poll() is not None:
            node_log.flush()
            last = (Path(node_log.name).read_text().strip().splitlines() or ["no output"])[-1]
            return _err("live", f"brain_motion_node exited at start-up: {last}")
        time.sleep(0.5)
        play = subprocess.run([str(bindir / "brain-motion"), "play", a.bag, "--rate", str(a.rate)],
                              env=env, capture_output=True, text=True,
                              preexec_fn=isolation.die_with_parent)
        if play.returncode != 0:
            print(play.stderr, file=sys.stderr, end="")
            return _err("live", "player failed")
        for line in play.stderr.strip().splitlines():
            print(f"live: {line}", file=sys.stderr)
        time.sleep(0.5)
    except _Terminated:
        _stop_children(node, rec)
        kept = f"; the recording so far is complete in {out_bag}" if out_bag.exists() else ""
        print(f"brain-motion live: stopped by SIGTERM; node and recorder stopped{kept}; "
              "no report", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        _stop_children(node, rec)
        kept = f"; the recording so far is complete in {out_bag}" if out_bag.exists() else ""
        print(f"brain-motion live: interrupted (SIGINT); node and recorder stopped{kept}; "
              "no report", file=sys.stderr)
        return 130
    finally:
        _stop_children(node, rec)
        for fh in (node_log, rec_log):
            if fh is not None:
                fh.close()
        signal.signal(signal.SIGTERM, old_term)
        if lock is not None:
            lock.close()
    accounting = None
    node_lines = Path(node_log.name).read_text().splitlines()
    for line in node_lines:
        if "accounting: " in line:
            try:
                accounting = json.loads(line.split("accounting: ", 1)[1])
            except json.JSONDecodeError:
                pass
    for line in node_lines:
        if "second source" in line:
            print(f"live: node: {line.split(']: ', 1)[-1]}", file=sys.stderr)
    if not out_bag.exists():
        return _err("live", f"recorder wrote no bag (see {rec_log.name})")
    from .evaluation.report import write_live_report
    try:
        path, summary = write_live_report(out_bag, out, config.theta_threshold_rad, accounting,
                                          a.bag)
    except OSError as exc:
        return _err("live", f"writing the report: {_os_error(exc)}")
    print("\n".join(summary))
    print(f"report          : {path}")
    # the exit status tells the truth: nothing usable processed is a failure
    if accounting is None:
        return _err("live", f"the node reported no accounting (see {node_log.name})")
    if not accounting.get("samples_in"):
        return _err("live", f"the node received no IMU sample from {a.bag}")
    if not accounting.get("processed"):
        rej = {k: v for k, v in accounting.get("rejected", {}).items() if v}
        return _err("live", f"no usable sample: {accounting['samples_in']} received, all rejected "
                            f"({', '.join(f'{k} {v}' for k, v in sorted(rej.items()))})")
    warn = mostly_rejected(accounting)
    if warn:
        print(f"brain-motion live: warning: {warn}", file=sys.stderr)
    return 0


def _stop_children(node, rec) -> None:
    """The node first (it publishes the end of an open impact), then the recorder."""
    # a second Ctrl-C or SIGTERM must not cut this short (SIGKILL still does; the children
    # then get SIGTERM from the kernel, PR_SET_PDEATHSIG)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    old_term = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        if node is not None and node.poll() is None:
            # the node exits once the recorder has acknowledged its last messages (at most
            # 0.3 s), and the recorder writes what it holds before it closes the bag
            _stop(node)
        if rec is not None and rec.poll() is None:
            _stop(rec, sig=signal.SIGTERM)
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, old_term)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="brain-motion", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    p = sub.add_parser("live", help="replay a bag through the live node over DDS, record, report")
    p.add_argument("bag")
    p.add_argument("-o", "--output", default="out")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--params", help="ROS params file for the node (config/brain_motion.yaml)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="run on this ROS domain (default: a free one, locked for the run)")
    p.add_argument("--wait", type=float, default=20.0,
                   help="wait up to this long for the node and recorder to find each other, s")
    p.set_defaults(func=cmd_live)

    p = sub.add_parser("play", help="publish a bag's input topics with their timing")
    p.add_argument("bag")
    p.add_argument("--rate", type=float, default=1.0, help="time scale (2 = twice as fast)")
    p.add_argument("--wait", type=float, default=10.0,
                   help="wait up to this long for subscribers before playing, s")
    p.set_defaults(func=cmd_play)

    p = sub.add_parser("record", help="write topics to an MCAP bag")
    p.add_argument("output", metavar="OUT.mcap")
    p.add_argument("--topics", nargs="+", default=None,
                   help="default: /brain/state /brain/injury_risk /diagnostics")
    p.add_argument("--duration", type=float, default=None, help="stop after this long, s")
    p.add_argument("--idle-timeout", type=float, default=None,
                   help="stop this long after the last message, s")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing OUT.mcap (never an input bag)")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("evaluate", help="run the node's per-sample code over bags, offline")
    p.add_argument("bags", metavar="BAG_OR_DIR")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR")
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--params", help="params file (ROS params-file form or plain mapping)")
    p.add_argument("--no-resume", action="store_true", help="re-evaluate every bag")
    p.add_argument("--no-report", action="store_true",
                   help="only the output bags and summary.json/.csv (no report.md, no PNGs)")
    p.add_argument("--plot-impacts", choices=("flagged", "all"), default="flagged",
                   help="report figures: an overview per bag and the flagged impacts "
                        "(default), or every impact (all)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_evaluate)

    from .identification.cli import add_subcommands as add_identification
    from .importers.cli import add_subcommand as add_import
    from .model.cli import add_subcommand as add_simulate
    add_simulate(sub)
    add_import(sub)
    add_identification(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    try:
        a = ap.parse_args(argv)
    finally:
        if _EARLY_SIGINT:
            first = (sys.argv[1:] if argv is None else list(argv))[:1]
            name = f"brain-motion {first[0]}" if first and not first[0].startswith("-") \
                else "brain-motion"
            print(f"{name}: interrupted (SIGINT) while starting; stopped", file=sys.stderr)
            return 130
    cmd = getattr(a, "cmd", None) or "?"
    if cmd == "import" and getattr(a, "import_format", None):
        cmd = f"import {a.import_format}"
    # Ctrl-C at any phase: one line, exit 130. The flag also catches an interrupt that
    # library code swallowed (a KeyboardInterrupt raised inside a finalizer or callback is
    # printed as "Exception ignored" and lost; the flag is not).
    interrupted = []

    def _on_sigint(signum, frame):
        interrupted.append(signum)
        raise KeyboardInterrupt

    if signal.getsignal(signal.SIGINT) in (signal.default_int_handler, _EARLY_HANDLER):
        signal.signal(signal.SIGINT, _on_sigint)
    if _EARLY_SIGINT:
        # it came between the parse above and the handler just installed: not lost
        print(f"brain-motion {cmd}: interrupted (SIGINT) while starting; stopped", file=sys.stderr)
        return 130
    try:
        rc = a.func(a)
    except KeyboardInterrupt:
        rc = None
        interrupted.append(signal.SIGINT)
    if interrupted and rc != 130:
        print(f"brain-motion {cmd}: interrupted (SIGINT); stopped, outputs written so far are "
              "complete (partial files are removed or renamed only when complete)", file=sys.stderr)
        return 130
    return rc


if __name__ == "__main__":
    sys.exit(main())
