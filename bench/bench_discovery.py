"""Discovery: output-error sensitivities (ours) vs the SINDy equation-error form, and the cost.

Run: ``.venv/bin/python bench/bench_discovery.py [OUT] [--impacts 36]`` (from the repository root;
needs the measured skull kinematics, BRAIN_MOTION_MEASURED or ../shared/data/measured).

For each brain case of :mod:`identification.truth_sim` with an effect outside the list
(and the null case) the list selection is run once, then discovery from it with

- ``output_error`` (the default of ``diagnose``): the residual ``meas - pred`` regressed
  on the model's linear sensitivities to each library term, terms evaluated on the
  predicted (noise-free) state;
- ``equation_error`` (the SINDy form, Brunton et al. 2016): the residual acceleration
  ``theta'' - f(theta, theta', u)`` of the Savitzky-Golay-smoothed measurement regressed
  on the terms evaluated on the smoothed measured state;

both with the same library, the same STLSQ + CV support choice and the same nonlinear
refit. The table gives the discovered terms, the final test nrmse (against the null
case's, the noise floor of these impacts) and the time. If pysindy is installed, the
STLSQ supports of the equation-error matrices are also computed with ``pysindy.STLSQ``
(a check of our STLSQ on the same matrices; not a dependency of the package).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brain_motion_node.identification import discovery as D  # noqa: E402
from brain_motion_node.identification.dataset import load_impacts, split_impacts, usable  # noqa: E402
from brain_motion_node.identification.diagnose import run_layer  # noqa: E402
from brain_motion_node.identification.truth_sim import write_cases  # noqa: E402

CASES = ("null", "outside", "outside_piecewise", "outside_coulomb", "outside_lowpass_input", "outside_softening")


def _pysindy_check(run):
    try:
        import pysindy as ps
    except ImportError:
        return "pysindy not installed"
    cols, Xp, Xu, y, _rows, _peaks = D.brain_library_equation_error(run.train, run.baseline.params)
    sd = Xp.std(axis=0)
    Z = Xp / np.where(sd > 0, sd, 1.0)
    # project out the unpenalised columns (pysindy's STLSQ has no unpenalised set)
    Q, _ = np.linalg.qr(Xu)
    Zp = Z - Q @ (Q.T @ Z)
    yp = y - Q @ (Q.T @ y)
    agree = 0
    sizes = []
    b = np.sort(np.abs(np.linalg.lstsq(Zp, yp, rcond=None)[0]))
    lams = np.geomspace(b[-1] * 0.9, max(b[0], b[-1] * 1e-4) * 1.1, 8)  # from one term left to all
    for lam in lams:
        ours = D.stlsq(Zp, yp, lam)
        opt = ps.STLSQ(threshold=lam, alpha=0.0, max_iter=20)
        opt.fit(Zp, yp)
        agree += int(np.array_equal(ours, np.abs(np.asarray(opt.coef_).ravel()) > 0))
        sizes.append(int(ours.sum()))
    return f"{agree}/{len(lams)} thresholds give the same support (support sizes {sizes})"


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    n = 36
    if "--impacts" in argv:
        i = argv.index("--impacts")
        n = int(argv[i + 1])
        del argv[i:i + 2]
    out = Path(argv[0] if argv else "/tmp/bench_discovery")
    write_cases(out, layers=("brain",), cases=CASES, n_impacts=n)
    rows = []
    floor = None
    for case in CASES:
        imps = usable(load_impacts(out / f"brain_{case}.mcap"), "brain")
        train, test = split_impacts(imps, 1.0 / 3.0)
        run = run_layer("brain", train, test, discovery=False, folds=0)  # the list on the main split only
        chosen = list(run.result["selected"]["effects"])
        list_test = run.result["selected"]["test"]["nrmse"]
        if case == "null":
            floor = list_test
        for method in ("output_error", "equation_error"):
            t = time.perf_counter()
            d = D.discover(run.train, run.test, run.selected_fit, chosen, method=method, baseline=run.baseline)
            dt = time.perf_counter() - t
            rows.append((case, method, run.result["baseline"]["test"]["nrmse"], "+".join(chosen) or "-",
                         list_test, "; ".join(x["term"] for x in d["terms"]) or "-", d["test"]["nrmse"], dt))
            print(f"{case:24s} {method:15s} base {rows[-1][2]:.4f} list {rows[-1][3]} {list_test:.4f} -> "
                  f"{rows[-1][5]} {d['test']['nrmse']:.4f} ({dt:.1f} s)", flush=True)
        if case == "outside":
            print("pysindy STLSQ check (equation-error matrices):", _pysindy_check(run))
    print(f"\nnoise floor (null case test nrmse): {floor:.4f}\n")
    print("| case | method | baseline | list selection | discovered | final test nrmse | / floor | time [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for c, m, b, ls, lt, terms, ft, dt in rows:
        print(f"| {c} | {m} | {b:.4f} | {ls} {lt:.4f} | {terms} | {ft:.4f} | {ft / floor:.2f} | {dt:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
