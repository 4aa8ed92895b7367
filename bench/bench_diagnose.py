"""Wall time of ``brain-motion diagnose`` per stage on 100 brain-layer impacts.

Run: ``.venv/bin/python bench/bench_diagnose.py [--impacts 100] [--folds 5] [--case outside]
[--fold-discovery confirm|full] [--workers 1] [--out DIR]`` (from the repository root).
Writes one bag of brain-layer impacts (1 kHz, the skull kinematics of the measured
mouthguard pairs' reference channels, 195 samples each; without the measured data seeded
synthetic pulses of 200 samples) with the truth of ``truth_sim`` case ``--case``: by default
``outside`` (a Maxwell branch, outside the candidate list), so the list's model stays above
the noise floor and discovery runs on the main split and on every fold - the most work
``diagnose`` does; ``--case null`` is the no-effect case (discovery not triggered). Runs
``diagnose`` with discovery and the K-fold stability check and prints the time of every
stage recorded in ``diagnosis.json["timings"]`` (prepare, list selection, noise floor,
discovery, stability - which includes discovery on the folds -, fold refits, residual
after), the total, the target (120 s) and ``uptime``'s load beside them. The baseline for
the ratio is the same diagnosis without the stability check (``--folds 0``), run in the
same process.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brain_motion_node.identification.diagnose import diagnose  # noqa: E402
from brain_motion_node.identification.truth_sim import (load_skull_kinematics, synthetic_kinematics,  # noqa: E402
                                                        write_case)

TARGET_S = 120.0


def _cpu_s():
    """CPU seconds of this process and its finished children (the fold workers)."""
    a = resource.getrusage(resource.RUSAGE_SELF)
    b = resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _load():
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--impacts", type=int, default=100)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=None,
                    help="processes for the folds (sets BRAIN_MOTION_DIAGNOSE_WORKERS)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-baseline", action="store_true", help="skip the --folds 0 run")
    ap.add_argument("--case", default="outside", help="truth_sim brain case (default outside: discovery runs)")
    ap.add_argument("--fold-discovery", choices=("confirm", "full"), default="confirm")
    a = ap.parse_args(argv)
    if a.workers is not None:
        os.environ["BRAIN_MOTION_DIAGNOSE_WORKERS"] = str(a.workers)
    out = Path(a.out or tempfile.mkdtemp(prefix="bench_diagnose_"))
    out.mkdir(parents=True, exist_ok=True)
    kin = load_skull_kinematics(n_impacts=a.impacts, stride=1)
    if kin is None or len(kin) < a.impacts:
        kin = synthetic_kinematics(a.impacts)
    bag = out / f"brain_{a.case}.mcap"
    t = time.perf_counter()
    write_case(bag, "brain", a.case, kin)
    print(f"wrote {len(kin)} impacts ({kin[0]['source'].split(' ')[0]}, {kin[0]['t'].size} samples, "
          f"{1.0 / (kin[0]['t'][1] - kin[0]['t'][0]):.0f} Hz) in {time.perf_counter() - t:.1f} s")
    print(f"load before: {_load()}")
    runs = []
    if not a.no_baseline:
        t, c = time.perf_counter(), _cpu_s()
        r0 = diagnose(bag, None, folds=0, figures=False, fold_discovery=a.fold_discovery)
        runs.append(("without stability (--folds 0)", time.perf_counter() - t, r0, _cpu_s() - c))
    t, c = time.perf_counter(), _cpu_s()
    r = diagnose(bag, out / "diag", folds=a.folds, figures=True, fold_discovery=a.fold_discovery)
    runs.append((f"with {a.folds}-fold stability, figures", time.perf_counter() - t, r, _cpu_s() - c))
    print(f"load after:  {_load()}")
    for label, wall, res, cpu in runs:
        tm = res["timings"]
        print(f"\ndiagnose {label}: wall {wall:.1f} s, CPU {cpu:.1f} s (incl. reading the bag and the report)")
        for k, v in tm.items():
            print(f"  {k:22s} {v:8.2f} s")
        if "discovery_s" not in tm:
            print(f"  discovery_s            not run ({res['discovery']['trigger']})")
        print(f"  selected {res['selected']['effect']}, discovered {[t['term'] for t in res['discovered']]}, "
              f"test nrmse {res['selected']['test']['nrmse']:.4f} (floor {res['residual']['noise_floor']['nrmse']:.4f}), "
              f"unexplained {res['unexplained']}")
    wall = runs[-1][1]
    print(f"\ntarget: < {TARGET_S:.0f} s -> {'met' if wall < TARGET_S else 'NOT met'} ({wall:.1f} s)")
    if len(runs) == 2:
        print(f"ratio with/without stability: {runs[1][1] / runs[0][1]:.2f}")
    (out / "bench_diagnose.json").write_text(json.dumps(
        {"impacts": a.impacts, "folds": a.folds, "case": a.case, "fold_discovery": a.fold_discovery, "workers": os.environ.get("BRAIN_MOTION_DIAGNOSE_WORKERS"),
         "runs": [{"label": l, "wall_s": w, "cpu_s": c, "timings": x["timings"]} for l, w, x, c in runs]},
        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
