"""``brain-motion simulate``: run the brain model over a kinematics CSV.

Usage::

    brain-motion simulate KINEMATICS.csv --params PARAMS.yaml [--model nonlinear|linear] -o OUT.csv
    .venv/bin/python -m brain_motion_node.model.cli KINEMATICS.csv --params subject1 -o OUT.csv

KINEMATICS.csv: a header row naming at least ``t, theta_s, theta_s_dot,
theta_s_ddot, x_s_ddot, z_s_ddot`` (SI, seed frame N, planar about y; column
order free, extra columns ignored). ``--params``: a YAML file with ``m, I,
d_x, d_z, k, c, alpha, beta, g`` or a bundled set name. OUT.csv: ``t,
theta_b, theta_b_dot, x_b, z_b`` (SI), from rest. Bad input: one line on
stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from ..core.plausibility import KINEMATICS_LIMITS
from ..io.atomic import atomic_file
from .params import PARAMETER_SETS, load_params
from .simulate import MODELS, N_FRAME_COLUMNS, OUTPUT_COLUMNS, simulate

__all__ = ["add_subcommand", "run_simulate", "main"]

PROG = "brain-motion simulate"


class _InputError(Exception):
    def __init__(self, where: str, why: str):
        super().__init__(f"{where}: {why}")


def read_kinematics_csv(path: Path) -> dict[str, np.ndarray]:
    """Read the N-frame columns of a kinematics CSV (header row required)."""
    try:
        fh = open(path, newline="", encoding="utf-8-sig")  # tolerate a BOM
    except OSError as exc:
        raise _InputError(str(path), f"cannot open ({exc.strerror or exc})") from None
    with fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise _InputError(str(path), "empty file (a header row is required)") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise _InputError(str(path), f"unreadable CSV ({exc})") from None
        names = [h.strip() for h in header]
        missing = [c for c in N_FRAME_COLUMNS if c not in names]
        if missing:
            raise _InputError(str(path), f"missing column(s) {', '.join(missing)} (header: {', '.join(names)})")
        index = {c: names.index(c) for c in N_FRAME_COLUMNS}
        cols: dict[str, list[float]] = {c: [] for c in N_FRAME_COLUMNS}
        try:
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not cell.strip() for cell in row):
                    continue
                for c, j in index.items():
                    if j >= len(row):
                        raise _InputError(str(path), f"line {lineno}: missing value for {c}")
                    cell = row[j].strip()
                    try:
                        value = float(cell)
                    except ValueError:
                        raise _InputError(str(path), f"line {lineno}: {c} is not a number: {cell!r}") from None
                    if not math.isfinite(value):
                        raise _InputError(str(path), f"line {lineno}: {c} is not finite: {cell!r}")
                    lim = KINEMATICS_LIMITS.get(c)
                    if lim is not None and abs(value) > lim:
                        raise _InputError(str(path), f"line {lineno}: {c} = {cell} is implausible "
                                          f"(|{c}| > {lim:g}, far beyond any sensor's range; "
                                          "see brain_motion_node/core/plausibility.py)")
                    cols[c].append(value)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise _InputError(str(path), f"unreadable CSV ({exc})") from None
    if not cols["t"]:
        raise _InputError(str(path), "no data rows")
    return {c: np.asarray(v, dtype=float) for c, v in cols.items()}


def write_output_csv(path: Path, out: dict[str, np.ndarray]) -> None:
    """Write ``t, theta_b, theta_b_dot, x_b, z_b`` with full double precision."""
    data = np.column_stack([out[c] for c in OUTPUT_COLUMNS])
    try:  # whole or not at all: a full disk or an interrupt leaves no half-written CSV
        with atomic_file(path) as fh:
            np.savetxt(fh, data, delimiter=",", header=",".join(OUTPUT_COLUMNS), comments="",
                       fmt="%.17g")
    except OSError as exc:
        raise _InputError(str(path), f"cannot write ({exc.strerror or exc})") from None


def run_simulate(args: argparse.Namespace) -> int:
    """Handler of ``simulate``; returns the exit status (0 ok, 2 bad input)."""
    try:
        out_path = Path(args.output).resolve()
        for given in (args.kinematics, args.params):
            if Path(str(given)).exists() and Path(str(given)).resolve() == out_path:
                raise _InputError(str(args.output), f"output would overwrite the input file {given}")
        try:
            params = load_params(args.params)
        except ValueError as exc:
            msg = str(exc)
            where = str(args.params)
            raise _InputError(where, msg[len(where) + 2:] if msg.startswith(where + ": ") else msg) from None
        kin = read_kinematics_csv(Path(args.kinematics))
        try:
            out = simulate(kin, params, model=args.model)
        except ValueError as exc:
            raise _InputError(str(args.kinematics), str(exc)) from None
        write_output_csv(Path(args.output), out)
    except _InputError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def _configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("kinematics", metavar="KINEMATICS.csv",
                        help="skull kinematics, header t,theta_s,theta_s_dot,theta_s_ddot,x_s_ddot,z_s_ddot (SI)")
    parser.add_argument("--params", default="default", metavar="PARAMS.yaml",
                        help=f"parameter YAML or bundled set ({', '.join(PARAMETER_SETS)}); default: default")
    parser.add_argument("--model", choices=MODELS, default="nonlinear",
                        help="nonlinear (constrained 1-DOF, default) or linear")
    parser.add_argument("-o", "--output", required=True, metavar="OUT.csv",
                        help="output CSV: t,theta_b,theta_b_dot,x_b,z_b (SI)")
    parser.set_defaults(func=run_simulate)


def add_subcommand(subparsers) -> argparse.ArgumentParser:
    """Register ``simulate`` on an argparse subparsers object; ``args.func(args)`` runs it."""
    parser = subparsers.add_parser(
        "simulate",
        help="simulate relative brain rotation from skull kinematics",
        description=__doc__.split("\n\n")[0],
    )
    _configure(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    _configure(parser)
    args = parser.parse_args(argv)
    return run_simulate(args)


if __name__ == "__main__":
    raise SystemExit(main())
