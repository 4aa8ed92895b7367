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

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from .bags import IMU_TOPIC, IMU_TYPE, BagError, ReadReport, read_messages


def _err(cmd: str, msg: str) -> int:
    print(f"brain-motion {cmd}: error: {msg}", file=sys.stderr)
    return 2


def _note(cmd: str, msg: str) -> None:
    print(f"brain-motion {cmd}: note: {msg}", file=sys.stderr)


def load_params_file(path: str | None) -> dict:
    """Flat pipeline parameters from a YAML file: the ROS params-file form
    (``<node>: {ros__parameters: {...}}``, nested groups allowed) or a plain mapping."""
    if not path:
        return {}
    import yaml
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{path}: no such file")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of parameters")
    for v in list(data.values()):
        if isinstance(v, dict) and "ros__parameters" in v:
            data = v["ros__parameters"]
            break
    if "/**" in data and isinstance(data["/**"], dict):
        data = data["/**"].get("ros__parameters", data)
    flat = {}

    def walk(prefix, d):
        for k, v in d.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(key + ".", v)
            else:
                flat[key] = v
    walk("", data)
    from .node_params import NODE_ONLY_PARAMS
    return {k: v for k, v in flat.items() if k not in NODE_ONLY_PARAMS}


def _config_from(params_file: str | None):
    from .pipeline import PipelineConfig
    return PipelineConfig.from_flat(load_params_file(params_file))


# -- evaluate ---------------------------------------------------------------------
def cmd_evaluate(a) -> int:
    from .evaluate import evaluate, progress_printer
    try:
        config = _config_from(a.params)
    except (ValueError, TypeError) as exc:
        return _err("evaluate", str(exc))
    try:
        summary = evaluate(a.bags, a.output, config, jobs=a.jobs, resume=not a.no_resume,
                           progress=None if a.quiet else progress_printer(),
                           report=not a.no_report, plot_impacts=a.plot_impacts)
    except BagError as exc:
        return _err("evaluate", str(exc))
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
    n = len(summary["impacts"])
    k = sum(1 for i in summary["impacts"] if i["at_risk"])
    print(f"evaluated {len(usable)} bag(s), {n} impact(s), {k} at risk -> {a.output}/summary.json"
          + ("" if a.no_report else f", {a.output}/report.md"))
    return 0


# -- play / record ------------------------------------------------------------------
def cmd_play(a) -> int:
    from .rostools import play
    return play(a.bag, a.rate, a.wait, log=lambda s: print(s, file=sys.stderr))


def cmd_record(a) -> int:
    from .rostools import record
    return record(a.output, a.topics, a.duration, a.idle_timeout,
                  log=lambda s: print(s, file=sys.stderr))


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


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()
    return proc.returncode


def cmd_live(a) -> int:
    bad = _check_input_bag("live", a.bag)
    if bad is not None:
        return bad
    try:
        config = _config_from(a.params)
    except (ValueError, TypeError) as exc:
        return _err("live", str(exc))
    out = Path(a.output)
    out.mkdir(parents=True, exist_ok=True)
    name = Path(a.bag).stem if Path(a.bag).is_file() else Path(a.bag).name
    out_bag = out / f"{name}_live.mcap"
    bindir = Path(sys.executable).parent
    env = dict(os.environ)
    if a.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(a.domain_id)
    # a replay is a new stream: its own restart-state file, started empty
    state_file = out / f"{name}_node.state.json"
    state_file.unlink(missing_ok=True)
    node_cmd = [str(bindir / "brain_motion_node"), "--ros-args"]
    if a.params:
        node_cmd += ["--params-file", a.params]
    node_cmd += ["-p", f"state_file:={state_file}"]
    node_log = open(out / f"{name}_node.log", "w")
    rec_log = open(out / f"{name}_recorder.log", "w")
    print(f"live: starting node and recorder, then playing {a.bag} at rate {a.rate} ...",
          file=sys.stderr)
    node = subprocess.Popen(node_cmd, env=env, stdout=node_log, stderr=subprocess.STDOUT)
    rec = subprocess.Popen([str(bindir / "brain-motion"), "record", str(out_bag)],
                           env=env, stdout=subprocess.PIPE, stderr=rec_log, text=True)
    try:
        # the recorder says when it sees the node's publishers; only then play, so that
        # the first impact is not lost to discovery
        if not _wait_for_line(rec, "recording:", a.wait):
            _note("live", f"recorder not matched to the node after {a.wait:.0f} s; playing anyway")
        if node.poll() is not None:
            node_log.flush()
            last = (Path(node_log.name).read_text().strip().splitlines() or ["no output"])[-1]
            return _err("live", f"brain_motion_node exited at start-up: {last}")
        time.sleep(0.5)
        play = subprocess.run([str(bindir / "brain-motion"), "play", a.bag, "--rate", str(a.rate)],
                              env=env, capture_output=True, text=True)
        if play.returncode != 0:
            print(play.stderr, file=sys.stderr, end="")
            return _err("live", "player failed")
        for line in play.stderr.strip().splitlines():
            print(f"live: {line}", file=sys.stderr)
        time.sleep(0.5)
    finally:
        _stop(node)
        time.sleep(1.0)
        _stop(rec)
        node_log.close()
        rec_log.close()
    accounting = None
    for line in Path(node_log.name).read_text().splitlines():
        if "accounting: " in line:
            try:
                accounting = json.loads(line.split("accounting: ", 1)[1])
            except json.JSONDecodeError:
                pass
    if not out_bag.exists():
        return _err("live", f"recorder wrote no bag (see {rec_log.name})")
    from .report import write_live_report
    path, summary = write_live_report(out_bag, out, config.theta_threshold_rad, accounting, a.bag)
    print("\n".join(summary))
    print(f"report          : {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="brain-motion", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    p = sub.add_parser("live", help="replay a bag through the live node over DDS, record, report")
    p.add_argument("bag")
    p.add_argument("-o", "--output", default="out")
    p.add_argument("--rate", type=float, default=1.0)
    p.add_argument("--params", help="ROS params file for the node (config/brain_motion.yaml)")
    p.add_argument("--domain-id", type=int, default=None)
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
    a = ap.parse_args(argv)
    try:
        return a.func(a)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
