"""``brain-motion fit`` and ``brain-motion diagnose`` (registered by :func:`add_subcommands`).

Errors a user can cause end with one line ``brain-motion <cmd>: error: ...`` on stderr
and exit status 2, never a traceback.
"""

from __future__ import annotations

import sys

__all__ = ["add_subcommands", "cmd_fit", "cmd_diagnose"]


def _err(cmd: str, msg: str) -> int:
    print(f"brain-motion {cmd}: error: {msg}", file=sys.stderr)
    return 2


def _setup(cmd, a):
    """(prior, estimator config) from --prior / --params; raises ValueError."""
    config = None
    prior = a.prior
    if a.params:
        from ..ros.param_check import load_pipeline_params as load_params_file
        from ..core.pipeline import PipelineConfig
        flat = load_params_file(a.params)
        pc = PipelineConfig.from_flat(flat)
        config = pc.estimator
        if prior is None and "model_params" in flat:
            prior = pc.model_params
    from ..model import load_params
    load_params(prior or "default")
    return prior or "default", config


def cmd_fit(a) -> int:
    from ..io.bags import BagError
    from .dataset import DatasetError
    from .fit import fit
    try:
        prior, config = _setup("fit", a)
        log = None if a.quiet else (lambda s: print(s, file=sys.stderr))
        if a.folds < 0 or a.folds == 1:
            raise ValueError(f"--folds must be 0 (off) or >= 2, got {a.folds}")
        from .bias import BOOTSTRAP_DRAWS
        draws = BOOTSTRAP_DRAWS if a.bias_draws is None else a.bias_draws
        if draws < 0 or draws == 1:
            raise ValueError(f"--bias-draws must be 0 (off) or >= 2, got {draws}")
        corr = None
        if a.sensing_correction:
            from .sensing_correction import correction_from_diagnosis
            corr = correction_from_diagnosis(a.sensing_correction)
        res = fit(a.bags, a.output, a.layer, prior, config, progress=log, folds=a.folds,
                  bias_draws=draws, sensing_correction=corr)
    except (DatasetError, BagError, ValueError, TypeError, OSError) as exc:
        return _err("fit", str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    print(f"fit ({res['layer']} layer, {res['impacts']} impacts) -> {res['params_file']}, "
          f"{a.output}/fit.json")
    return 0


def cmd_diagnose(a) -> int:
    from ..io.bags import BagError
    from .dataset import DatasetError
    from .diagnose import diagnose
    try:
        prior, config = _setup("diagnose", a)
        if not (0.0 < a.test_fraction < 1.0):
            raise ValueError(f"--test-fraction must be in (0, 1), got {a.test_fraction}")
        log = None if a.quiet else (lambda s: print(s, file=sys.stderr))
        if a.folds < 0 or a.folds == 1:
            raise ValueError(f"--folds must be 0 (off) or >= 2, got {a.folds}")
        from .bias import BOOTSTRAP_DRAWS_DIAGNOSE
        draws = BOOTSTRAP_DRAWS_DIAGNOSE if a.bias_draws is None else a.bias_draws
        if draws < 0 or draws == 1:
            raise ValueError(f"--bias-draws must be 0 (off) or >= 2, got {draws}")
        res = diagnose(a.bags, a.output, a.layer, prior, config, a.test_fraction,
                       figures=not a.no_figures, progress=log, folds=a.folds, workers=a.workers,
                       discovery=not a.no_discovery, fold_discovery=a.fold_discovery,
                       bias_draws=draws)
    except (DatasetError, BagError, ValueError, TypeError, OSError) as exc:
        return _err("diagnose", str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    s = res["selected"]
    print(f"diagnose ({res['layer']} layer, {res['impacts']['train']} train / {res['impacts']['test']} test "
          f"impacts): baseline test nrmse {res['baseline']['test']['nrmse']:.4f}; selected "
          f"{s['effect'] or 'nothing'}"
          + "".join(f" + discovered `{t['term']}`" for t in res.get("discovered") or [])
          + f" (test nrmse {s['test']['nrmse']:.4f}); unexplained "
          f"{str(res['unexplained']).lower()} -> {a.output}/diagnosis.json, {a.output}/report.md")
    return 0


def _common(p):
    p.add_argument("bags", metavar="BAG_OR_DIR")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR")
    p.add_argument("--layer", choices=("brain", "sensing"), default=None,
                   help="default: brain if /head/brain_rotation_measured is present, else sensing")
    p.add_argument("--prior", default=None,
                   help="brain parameter set (bundled name or YAML) whose m, I, alpha, beta are held "
                        "and whose k, c, d_x, d_z start the fit (default: the params file's model_params, "
                        "else 'default')")
    p.add_argument("--params", default=None,
                   help="node params file: the declared sensor placement and the smoother settings")
    p.add_argument("--quiet", action="store_true")


def add_subcommands(subparsers) -> None:
    """Register ``fit`` and ``diagnose`` on an argparse subparsers object."""
    p = subparsers.add_parser("fit", help="identify the baseline parameters from measured data "
                                          "(time and frequency domain, with CIs) and write a params file")
    _common(p)
    p.add_argument("--folds", type=int, default=5,
                   help="K of the fold-jackknife intervals (baseline refitted K times; default 5, 0 = off)")
    p.add_argument("--bias-draws", type=int, default=None,
                   help="draws of the bootstrap bias correction (brain layer; default 16, 0 = off)")
    p.add_argument("--sensing-correction", default=None, metavar="DIAGNOSIS_JSON",
                   help="brain layer: correct the IMU by the effects a sensing-layer diagnosis of this "
                        "sensor selected (diagnosis.json of brain-motion diagnose on IMU/reference pairs): "
                        "misalignment and lever arm into the placement, gain and band limits applied to "
                        "the smoothed kinematics")
    p.set_defaults(func=cmd_fit)
    p = subparsers.add_parser("diagnose", help="find the residual of the baseline, trace it to an effect, "
                                               "report the error before and after")
    _common(p)
    p.add_argument("--test-fraction", type=float, default=1.0 / 3.0,
                   help="fraction of impacts held out for testing (default 1/3)")
    p.add_argument("--folds", type=int, default=5,
                   help="K of the stability check: the whole selection is repeated on K folds of the "
                        "impacts and an effect is reported only if chosen in >= 80%% of them "
                        "(default 5; 0 = off)")
    p.add_argument("--workers", type=int, default=None,
                   help="processes for the fold runs (default: env BRAIN_MOTION_DIAGNOSE_WORKERS, else min(2, CPUs))")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--no-discovery", action="store_true",
                   help="stop after the candidate list (no search of the term library)")
    p.add_argument("--fold-discovery", choices=("confirm", "full"), default="confirm",
                   help="how the folds repeat discovery when the main split ran it: refit the main "
                        "split's terms on each fold (confirm, default) or search the library on each fold (full)")
    p.add_argument("--bias-draws", type=int, default=None,
                   help="draws of the bootstrap bias correction of the final model (brain layer; "
                        "default 8, 0 = off)")
    p.set_defaults(func=cmd_diagnose)


def main(argv=None) -> int:
    """Stand-alone entry (``python -m brain_motion_node.identification.cli``)."""
    import argparse
    ap = argparse.ArgumentParser(prog="brain-motion")
    sub = ap.add_subparsers(dest="cmd", required=True)
    add_subcommands(sub)
    a = ap.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
