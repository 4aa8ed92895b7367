"""Transmissibility plots of the bundled parameter sets.

``.venv/bin/python -m brain_motion_node.model.figures [OUTDIR]`` writes
``model_transmissibility_<set>.png`` (default OUTDIR: ``docs/figures`` of the
repository) showing |theta_b / theta_s''| and its phase over 1-100 Hz for the
rotation-only input and the A.9-coupled input (f_x = theta_s'' / C).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .frequency import transmissibility
from .params import load_params

SETS = ("subject1", "subject2", "subject3", "pmhs")


def plot_set(name: str, outdir: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = load_params(name)
    f = np.logspace(0, 2, 600)
    H = transmissibility(p, f)
    Hc = transmissibility(p, f, C="params") if p.C is not None else None
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 6.0))
    ax1.loglog(f, np.abs(H), label="rotation only (f = 0)")
    if Hc is not None:
        ax1.loglog(f, np.abs(Hc), "--", label=f"coupled A.9, C = {p.C:g} 1/m (head axes)")
    for ax in (ax1, ax2):
        ax.axvline(p.f_n_hz, color="0.5", lw=0.8, ls=":")
        ax.grid(True, which="both", alpha=0.3)
    ax1.set_ylabel("|theta_b / theta_s''|  [s^2]")
    ax1.set_title(
        f"{name}: f_n = {p.f_n_hz:.2f} Hz, zeta = {p.zeta:.3f}, "
        f"I_cor = {p.I_cor * 1e3:.2f} g m^2, k = {p.k:g} N m/rad"
    )
    ax1.legend(loc="lower left", fontsize=8)
    ax2.semilogx(f, np.degrees(np.unwrap(np.angle(H))), label="rotation only")
    if Hc is not None:
        ax2.semilogx(f, np.degrees(np.unwrap(np.angle(Hc))), "--", label="coupled")
    ax2.set_ylabel("phase [deg]")
    ax2.set_xlabel("frequency [Hz]  (dotted: f_n)")
    ax2.set_xlim(1, 100)
    fig.tight_layout()
    outdir.mkdir(parents=True, exist_ok=True)
    path = outdir / f"model_transmissibility_{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    outdir = Path(argv[0]) if argv else Path(__file__).resolve().parents[2] / "docs" / "figures"
    for name in SETS:
        print(plot_set(name, outdir))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
