#!/usr/bin/env python3
"""Write the diagnosis test cases (bags with undeclared effects), run ``diagnose`` on them,
and regenerate the identification figures of docs/.

    .venv/bin/python scripts/make_diagnosis_cases.py OUT                 # write OUT/cases/*.mcap + cases.json
    .venv/bin/python scripts/make_diagnosis_cases.py OUT --run           # ... and diagnose each -> OUT/<case>/, OUT/summary.md
    .venv/bin/python scripts/make_diagnosis_cases.py OUT --real          # diagnose the measured mouthguard pairs -> OUT/mouthguard/
    .venv/bin/python scripts/make_diagnosis_cases.py OUT --run --real --docs-figures   # ... and copy docs/figures/ident_*.png

The skull kinematics come from the measured data folder (BRAIN_MOTION_MEASURED or
../shared/data/measured); nothing measured is written into the repository.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from brain_motion_node.identification.diagnose import diagnose  # noqa: E402
from brain_motion_node.identification.fit import fit  # noqa: E402
from brain_motion_node.identification.truth_sim import write_cases  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("--impacts", type=int, default=36)
    ap.add_argument("--run", action="store_true")
    ap.add_argument("--real", action="store_true")
    ap.add_argument("--docs-figures", action="store_true")
    ap.add_argument("--measured", default=None)
    a = ap.parse_args(argv)
    out = Path(a.out)
    cases = out / "cases"
    manifest = write_cases(cases, measured_dir=a.measured, n_impacts=a.impacts)
    print(f"wrote {len(manifest)} case bags ({manifest[0]['source']} kinematics) -> {cases}")
    rows = []
    if a.run:
        for m in manifest:
            t = time.perf_counter()
            name = Path(m["bag"]).stem
            r = diagnose(cases / m["bag"], out / name)
            s = r["selected"]
            nf = r["residual"]["noise_floor"]
            st = r.get("stability", {})
            fr = st.get("frequency", {})
            freq = ", ".join(f"{e} {f:.0%}" for e, f in fr.items() if f > 0) or "-"
            rows.append((name, m["effect"], s["effect"], r["baseline"]["test"]["nrmse"], s["test"]["nrmse"],
                         nf["nrmse"], nf["uncertainty"], freq, r["unexplained"], time.perf_counter() - t))
            print(f"{name:34s} truth {str(m['effect']):30s} selected {str(s['effect']):24s} "
                  f"nrmse {rows[-1][3]:.4f} -> {rows[-1][4]:.4f} floor {nf['nrmse']:.4f} +/- {nf['uncertainty']:.4f} "
                  f"folds {freq} unexplained {r['unexplained']} ({rows[-1][-1]:.1f} s)", flush=True)
        lines = ["| case | truth effect | selected | baseline test nrmse | selected test nrmse | noise floor | "
                 "chosen in (5 folds) | unexplained | time [s] |",
                 "|---|---|---|---|---|---|---|---|---|"]
        lines += [f"| {n} | {e} | {s} | {b:.4f} | {t:.4f} | {f:.4f} +/- {u:.4f} | {q} | {x} | {dt:.1f} |"
                  for n, e, s, b, t, f, u, q, x, dt in rows]
        (out / "summary.md").write_text("\n".join(lines) + "\n")
        fit(cases / "brain_null.mcap", out / "fit_brain_null")
    if a.real:
        from brain_motion_node.importers.mouthguard import import_mouthguard_pairs
        import os
        measured = Path(a.measured or os.environ.get("BRAIN_MOTION_MEASURED") or REPO / ".." / "shared" / "data" / "measured")
        bags = out / "mouthguard_bags"
        import_mouthguard_pairs(measured / "mouthguard_pairs.npz", bags)
        r = diagnose(bags, out / "mouthguard")
        fit(bags, out / "fit_mouthguard")
        print(f"mouthguard pairs: selected {r['selected']['effect']}, test nrmse "
              f"{r['baseline']['test']['nrmse']:.4f} -> {r['selected']['test']['nrmse']:.4f}, "
              f"unexplained {r['unexplained']}")
    if a.docs_figures:
        fig = REPO / "docs" / "figures"
        fig.mkdir(parents=True, exist_ok=True)
        copies = []
        if a.run:
            for src, dst in (("brain_second_mode/overlay.png", "ident_brain_second_mode_overlay.png"),
                             ("brain_second_mode/residual_spectrum.png", "ident_brain_second_mode_spectrum.png"),
                             ("brain_outside/residual_time.png", "ident_brain_outside_residual.png"),
                             ("sensing_sensor_mount_dynamics/overlay.png", "ident_sensing_mount_overlay.png"),
                             ("fit_brain_null/transmissibility.png", "ident_brain_transmissibility.png"),
                             ("brain_outside_piecewise/overlay.png",
                              "ident_brain_piecewise_discovery_overlay.png")):
                copies.append((out / src, fig / dst))
        if a.real:
            for k in ("overlay", "residual_spectrum", "residual_time", "error_bars"):
                copies.append((out / "mouthguard" / f"{k}.png", fig / f"ident_mouthguard_{k}.png"))
        for s, d in copies:
            shutil.copyfile(s, d)
            print(f"figure -> {d.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
