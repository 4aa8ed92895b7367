"""``brain-motion import <format> ...``: write contract bags from measurement files.

Sub-commands::

    brain-motion import dts CSV... -o OUT               DTS SLICEWare CSV exports
    brain-motion import csv CSV... -o OUT               the plain CSV layout (docs/importers.md)
    brain-motion import mouthguard-pairs NPZ -o DIR     paired mouthguard/reference set
    brain-motion import kinematics-mat MAT -o DIR       MATLAB 'impact' kinematics structs

``OUT`` (dts, csv) is a directory (one bag per input, named by the input's stem) or,
with a single input, a ``.mcap`` path. A file that cannot be imported gives one line
``brain-motion import <fmt>: error: <file>: <why>`` on stderr; with several inputs the
good ones are still written, and the exit status is 2 if any input failed (0 otherwise).
An output never overwrites an input file.

Standalone (before the main CLI registers it): ``.venv/bin/python -m brain_motion_node.importers.cli``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .to_bag import DEFAULT_TIME_OFFSET_S, ImporterError

__all__ = ["add_subcommand", "run_import", "main"]

_DESCRIPTION = "Write contract bags (docs/bag_contract.md) from measurement files; formats in docs/importers.md."


def _err(fmt: str, msg: str) -> None:
    print(f"brain-motion import {fmt}: error: {msg}", file=sys.stderr)


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == Path(b).resolve()
    except OSError:
        return False


def _per_file(fmt: str, a, series_of) -> int:
    """dts / csv: one bag per input file."""
    from .to_bag import write_series_bag
    inputs = [Path(p) for p in a.inputs]
    out = Path(a.output)
    single = out.suffix == ".mcap"
    if single and len(inputs) > 1:
        _err(fmt, f"{out}: a single .mcap output takes one input file, got {len(inputs)} "
                  "(give a directory)")
        return 2
    if single and out.is_dir():
        _err(fmt, f"{out}: is a directory, not a .mcap path")
        return 2
    if not single and out.exists() and not out.is_dir():
        _err(fmt, f"{out}: exists and is not a directory")
        return 2
    failed = 0
    used: dict[str, Path] = {}
    for src in inputs:
        target = out if single else out / f"{src.stem}.mcap"
        if any(_same(target, i) for i in inputs):
            _err(fmt, f"{src}: output {target} would overwrite an input file")
            failed += 1
            continue
        key = str(target.resolve())
        if key in used:
            _err(fmt, f"{src}: output {target} already written from {used[key]} (same file stem)")
            failed += 1
            continue
        try:
            s = series_of(src)
            write_series_bag(target, s, a.time_offset, source_path=src)
        except ImporterError as exc:
            _err(fmt, str(exc))
            failed += 1
            continue
        except OSError as exc:
            _err(fmt, f"{target}: cannot write ({exc.strerror or exc})")
            failed += 1
            continue
        used[key] = src
        print(f"{src} -> {target} ({len(s.t_s)} samples, frame_id {s.frame_id})")
    return 2 if failed else 0


def _cmd_dts(a) -> int:
    from .dts_bag import dts_series
    return _per_file("dts", a, dts_series)


def _cmd_csv(a) -> int:
    from .csv_layout import read_plain_csv
    return _per_file("csv", a, read_plain_csv)


def _to_dir(fmt: str, a, fn) -> int:
    src, out = Path(a.input), Path(a.output)
    if out.suffix == ".mcap" or (out.exists() and not out.is_dir()):
        _err(fmt, f"{out}: -o must be a directory (one bag per impact)")
        return 2
    try:
        paths = fn(src, out)
    except ImporterError as exc:
        _err(fmt, str(exc))
        return 2
    except OSError as exc:
        _err(fmt, f"{out}: cannot write ({exc.strerror or exc})")
        return 2
    print(f"{src} -> {out}: {len(paths)} bag(s) ({paths[0].name} ... {paths[-1].name})")
    return 0


def _cmd_mouthguard(a) -> int:
    from .mouthguard import import_mouthguard_pairs
    return _to_dir("mouthguard-pairs", a, lambda s, o: import_mouthguard_pairs(
        s, o, rate_hz=a.rate_hz, time_offset_s=a.time_offset,
        reference_as_imu=a.reference_as_imu, prefix=a.prefix))


def _cmd_mat(a) -> int:
    from .kinematics_mat import import_kinematics_mat
    return _to_dir("kinematics-mat", a, lambda s, o: import_kinematics_mat(
        s, o, axes=a.axes, prefix=a.prefix, reference=not a.no_reference,
        time_offset_s=a.time_offset))


def _common(p, many: bool) -> None:
    if many:
        p.add_argument("inputs", nargs="+", metavar="FILE")
        p.add_argument("-o", "--output", required=True, metavar="OUT",
                       help="output directory, or a .mcap path for a single input")
    else:
        p.add_argument("input", metavar="FILE")
        p.add_argument("-o", "--output", required=True, metavar="DIR",
                       help="output directory (one bag per impact)")
    p.add_argument("--time-offset", type=float, default=DEFAULT_TIME_OFFSET_S, metavar="S",
                   help="stamp = source time + S, s (default %(default)g: source t=0 -> stamp 1 s)")


def _configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="import_format", required=True, metavar="FORMAT")
    p = sub.add_parser("dts", help="DTS SLICEWare CSV exports (SAE J211, deg/s or rad/s, g or m/s^2)")
    _common(p, True)
    p.set_defaults(func=_cmd_dts)
    p = sub.add_parser("csv", help="the plain CSV layout of docs/importers.md")
    _common(p, True)
    p.set_defaults(func=_cmd_csv)
    p = sub.add_parser("mouthguard-pairs", help="paired mouthguard/reference NPZ, one bag per impact")
    _common(p, False)
    p.add_argument("--rate-hz", type=float, default=1000.0, help="sample rate, Hz (default 1000)")
    p.add_argument("--prefix", default="impact", help="bag name prefix (default impact)")
    p.add_argument("--reference-as-imu", action="store_true",
                   help="write the reference sensor as /head/imu (frame head) instead")
    p.set_defaults(func=_cmd_mouthguard)
    p = sub.add_parser("kinematics-mat", help="MATLAB struct 'impact' (t, ang_vel, ang_acc, lin_acc_CG)")
    _common(p, False)
    p.add_argument("--axes", choices=("sae_j211", "rep103"), default="sae_j211",
                   help="axes of the file (default sae_j211, assumed: the source does not say)")
    p.add_argument("--prefix", default=None, help="bag name prefix (default: the file's stem)")
    p.add_argument("--no-reference", action="store_true",
                   help="do not copy the CG kinematics to /head/kinematics_reference")
    p.set_defaults(func=_cmd_mat)


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Register ``import`` on an argparse subparsers object; ``args.func(args)`` -> exit code."""
    parser = subparsers.add_parser("import", help="write contract bags from measurement files",
                                   description=_DESCRIPTION)
    _configure(parser)
    return parser


def run_import(argv: list[str]) -> int:
    """Parse ``argv`` (after ``import``) and run it; returns the exit code."""
    parser = argparse.ArgumentParser(prog="brain-motion import",
                                     description=_DESCRIPTION)
    _configure(parser)
    args = parser.parse_args(argv)
    return args.func(args)


def main(argv: list[str] | None = None) -> int:
    return run_import(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    raise SystemExit(main())
