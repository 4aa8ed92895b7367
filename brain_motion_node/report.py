"""Reports: markdown with PNG plots, from output bags (``/brain/state``, ``/brain/injury_risk``).

Used by ``brain-motion live`` (one bag recorded from the live node) and by
``brain-motion evaluate`` (many bags). Per impact: skull angular velocity and
acceleration (sagittal), theta_b of the three planes (sagittal, coronal, axial) with their
2-sigma bands and the flag threshold, and the risk value with the flag; across impacts:
distributions of the flag's combined rotation, BrIC, DAMAGE and the flag rate.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from . import cdr
from .bags import RISK_TOPIC, RISK_TYPE, STATE_TOPIC, STATE_TYPE, ReadReport, read_messages

MAX_IMPACT_FIGURES = 40


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_png(fig, png: Path, dpi: int = 90) -> None:
    """Atomic: an interrupted run never leaves a half-written PNG under its final name."""
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(png.stem + ".partial.png")
    try:
        fig.savefig(tmp, dpi=dpi)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())  # a full disk shows here, not after the rename
        os.replace(tmp, png)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    """``path`` whole or not at all: a failed write (disk full, interrupt) leaves no file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".partial")
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_outputs(path) -> dict:
    """Decode an output bag into arrays: state fields by stamp, risk records."""
    report = ReadReport(str(path))
    states, risks = [], []
    for m in read_messages(path, {STATE_TOPIC: STATE_TYPE, RISK_TOPIC: RISK_TYPE}, report):
        if m.topic == STATE_TOPIC:
            states.append(cdr.decode_brain_state(m.data))
        else:
            risks.append(cdr.decode_injury_risk(m.data))
    states.sort(key=lambda d: d["stamp_ns"])
    out = {"report": report, "risks": risks, "model": states[0]["model"] if states else ""}
    keys = ("stamp_ns",) + cdr.BRAIN_STATE_FIELDS + cdr.BRAIN_STATE_PLANE_FIELDS
    for k in keys:
        out[k] = np.array([d[k] for d in states], dtype=np.int64 if k in ("stamp_ns", "impact_id") else float)
    out["t"] = out["stamp_ns"] * 1e-9 if len(states) else np.zeros(0)
    return out


def impacts_from_risks(risks: list[dict]) -> list[dict]:
    """The last InjuryRisk of each impact id (the one with impact_complete)."""
    last = {}
    for r in risks:
        last[r["impact_id"]] = r
    return [last[k] for k in sorted(last) if k]


def plot_impact(out: dict, impact_id: int, png: Path, theta_threshold: float, t_window=None,
                title: str = "") -> None:
    """Skull kinematics, theta_b and risk of one impact (or the whole bag if impact_id == 0)."""
    plt = _plt()
    t = out["t"]
    if len(t) == 0:
        return
    if impact_id:
        idx = np.flatnonzero(out["impact_id"] == impact_id)
        if len(idx) == 0:
            return
        t0, t1 = t[idx[0]] - 0.03, t[idx[-1]] + 0.05
    else:
        t0, t1 = t[0], t[-1]
    if t_window is not None:
        t0, t1 = t_window
    sel = (t >= t0) & (t <= t1)
    tt = (t[sel] - t[sel][0]) * 1e3 if sel.any() else t[sel]
    tref = t[sel][0] if sel.any() else 0.0
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    ax[0].plot(tt, out["skull_angular_velocity"][sel], color="C0", label="omega_y (rad/s)")
    ax0b = ax[0].twinx()
    ax0b.plot(tt, out["skull_angular_acceleration"][sel] / 1e3, color="C1", lw=0.8,
              label="alpha_y (krad/s^2)")
    ax[0].set_ylabel("skull omega_y [rad/s]", color="C0")
    ax0b.set_ylabel("skull alpha_y [krad/s^2]", color="C1")
    ax[0].set_title(title or f"impact {impact_id}")
    for key, var, name, col in (("theta", "theta_variance", "sagittal (about y)", "C2"),
                                ("theta_coronal", "theta_variance_coronal", "coronal (about x)", "C4"),
                                ("theta_axial", "theta_variance_axial", "axial (about z)", "C5")):
        if key not in out:
            continue
        th = out[key][sel]
        sd = np.sqrt(np.maximum(out[var][sel], 0.0))
        ax[1].plot(tt, th * 1e3, color=col, lw=1.2, label=f"theta_b {name}")
        ax[1].fill_between(tt, (th - 2 * sd) * 1e3, (th + 2 * sd) * 1e3, color=col, alpha=0.2,
                           label="±2 sigma" if key == "theta" else None)
    if math.isfinite(theta_threshold):
        for s in (1, -1):
            ax[1].axhline(s * theta_threshold * 1e3, color="r", ls="--", lw=0.8,
                          label="flag threshold (combined rotation)" if s == 1 else None)
    ax[1].set_ylabel("theta_b [mrad]")
    ax[1].legend(loc="upper right", fontsize=8)
    rs = [r for r in out["risks"] if (not impact_id or r["impact_id"] == impact_id)
          and t0 <= r["stamp_ns"] * 1e-9 <= t1]
    if rs:
        rt = (np.array([r["stamp_ns"] for r in rs]) * 1e-9 - tref) * 1e3
        ax[2].step(rt, [r["risk"] for r in rs], where="post", color="C3", label="risk")
        ax[2].step(rt, [1.0 if r["at_risk"] else 0.0 for r in rs], where="post", color="k",
                   lw=0.8, ls=":", label="at_risk")
        ax[2].legend(loc="upper left", fontsize=8)
    ax[2].set_ylim(-0.05, 1.05)
    ax[2].set_ylabel("risk / flag")
    ax[2].set_xlabel("time [ms] from " + f"{tref:.3f} s")
    fig.tight_layout()
    save_png(fig, png)
    plt.close(fig)


def plot_distributions(impacts: list[dict], png: Path, theta_threshold: float) -> None:
    plt = _plt()
    fig, ax = plt.subplots(1, 4, figsize=(13, 3.2))
    pt = np.array([i.get("peak_theta_combined_rad", i["peak_theta_rad"]) for i in impacts]) * 1e3
    ax[0].hist(pt, bins=20, color="C2")
    if math.isfinite(theta_threshold):
        ax[0].axvline(theta_threshold * 1e3, color="r", ls="--", label="threshold")
        ax[0].legend(fontsize=8)
    ax[0].set_xlabel("combined rotation of the 3 planes [mrad]")
    ax[0].set_ylabel("impacts")
    ax[1].hist([i["bric"] for i in impacts], bins=20, color="C0")
    ax[1].set_xlabel("BrIC")
    ax[2].hist([i["damage"] for i in impacts], bins=20, color="C1")
    ax[2].set_xlabel("DAMAGE")
    n = len(impacts)
    k = sum(1 for i in impacts if i["at_risk"])
    ax[3].bar(["not at risk", "at risk"], [n - k, k], color=["C7", "C3"])
    ax[3].set_title(f"flag rate {k}/{n}")
    fig.tight_layout()
    save_png(fig, png)
    plt.close(fig)


def _impact_table(impacts: list[dict], with_bag: bool) -> list[str]:
    head = ("| bag " if with_bag else "|") + \
        "| impact | start [s] | complete | peak theta sag / cor / ax [mrad] | combined [mrad] (plane) | at_risk | risk | BrIC | DAMAGE | HIC15 | peak omega [rad/s] | peak alpha [rad/s^2] | peak a [g] |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for i in impacts:
        row = (f"| {i['bag']} " if with_bag else "|") + (
            f"| {i['impact_id']} | {i['start_time_s']:.3f} | {'yes' if i['complete'] else 'no'} | "
            f"{i['peak_theta_rad'] * 1e3:.2f} / {i.get('peak_theta_coronal_rad', 0.0) * 1e3:.2f} / "
            f"{i.get('peak_theta_axial_rad', 0.0) * 1e3:.2f} | "
            f"{i.get('peak_theta_combined_rad', 0.0) * 1e3:.2f} ({i.get('dominant_plane', '')}) | "
            f"{'**yes**' if i['at_risk'] else 'no'} | "
            f"{i['risk']:.2f} | {i['bric']:.3f} | {i['damage']:.3f} | {i['hic15']:.1f} | "
            f"{i['peak_angular_velocity_rad_s']:.1f} | {i['peak_angular_acceleration_rad_s2']:.0f} | "
            f"{i['peak_linear_acceleration_m_s2'] / 9.80665:.1f} |")
        lines.append(row)
    return lines


def write_evaluation_report(summary: dict, outdir: Path) -> Path:
    """report.md + PNGs for an ``evaluate`` run."""
    outdir = Path(outdir)
    fig_dir = outdir / "figures"
    thr = float(summary["parameters"].get("theta_threshold_rad", float("nan")))
    impacts = summary["impacts"]
    lines = ["# brain_motion evaluation report", "",
             f"Parameters hash `{summary['config_hash']}`; model "
             f"`{next((b['model'] for b in summary['bags'] if 'model' in b), '?')}` in the sagittal, "
             f"coronal and axial planes; flag at combined rotation "
             f"sqrt(sum (w_i peak |theta_i|)^2) > {thr * 1e3:.2f} mrad (docs/risk.md).", ""]
    n_bags = len(summary["bags"])
    errors = [b for b in summary["bags"] if "error" in b]
    n_in = sum(b.get("samples_in", 0) for b in summary["bags"])
    n_proc = sum(b.get("processed", 0) for b in summary["bags"])
    lines += [f"- bags: {n_bags} ({len(errors)} unusable)",
              f"- IMU samples: {n_in} in, {n_proc} processed, {n_in - n_proc} rejected",
              f"- impacts: {len(impacts)}, at risk: {sum(1 for i in impacts if i['at_risk'])}", ""]
    for b in errors:
        lines.append(f"- unusable: {b['error']}")
    for b in summary["bags"]:
        for note in b.get("notes", []):
            lines.append(f"- note ({b['bag']}): {note}")
        if b.get("samples_rejected"):
            lines.append(f"- rejected in {b['bag']}: {json.dumps(b['samples_rejected'])}")
    lines.append("")
    if impacts:
        plot_distributions(impacts, fig_dir / "distributions.png", thr)
        lines += ["## Across impacts", "", "![distributions](figures/distributions.png)", ""]
        lines += ["## Impacts", ""] + _impact_table(impacts, True) + [""]
    shown = 0
    for b in summary["bags"]:
        if "error" in b or not b["impacts"]:
            continue
        out = load_outputs(b["output"])
        for s in b["impacts"]:
            if shown >= MAX_IMPACT_FIGURES:
                break
            png = fig_dir / f"{b['bag']}_impact{s['impact_id']}.png"
            plot_impact(out, s["impact_id"], png, thr,
                        title=f"{b['bag']}: impact {s['impact_id']}")
            lines += [f"### {b['bag']}, impact {s['impact_id']}", "",
                      f"![{b['bag']} impact {s['impact_id']}](figures/{png.name})", ""]
            shown += 1
    if len(impacts) > shown:
        lines.append(f"({len(impacts) - shown} more impacts not plotted; see summary.csv)")
    path = outdir / "report.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path


def write_live_report(out_bag: Path, outdir: Path, theta_threshold: float, accounting: dict | None,
                      source: str) -> tuple[Path, list[str]]:
    """report.md + PNGs for a bag recorded from the live node. Returns (path, summary lines)."""
    out = load_outputs(out_bag)
    impacts = impacts_from_risks(out["risks"])
    fig_dir = Path(outdir) / "figures"
    name = Path(out_bag).stem
    overview = fig_dir / f"{name}_overview.png"
    plot_impact(out, 0, overview, theta_threshold, title=f"{name}: whole recording")
    lines = [f"# brain_motion live run: {source}", "",
             f"Recorded from the live node over DDS into `{Path(out_bag).name}`; model "
             f"`{out['model']}` in the sagittal, coronal and axial planes; flag at combined "
             f"rotation > {theta_threshold * 1e3:.2f} mrad.", ""]
    n_states = len(out["t"])
    summary = [f"source bag      : {source}",
               f"output bag      : {out_bag}",
               f"model           : {out['model']}",
               f"/brain/state    : {n_states} message(s)",
               f"/brain/injury_risk: {len(out['risks'])} message(s)"]
    if accounting:
        summary.append(f"IMU samples     : {accounting.get('samples_in')} in, "
                       f"{accounting.get('processed')} processed, rejected "
                       f"{json.dumps({k: v for k, v in accounting.get('rejected', {}).items() if v})}")
    summary.append(f"impacts         : {len(impacts)}, at risk: {sum(1 for r in impacts if r['at_risk'])}")
    for r in impacts:
        summary.append(
            f"  impact {r['impact_id']}: peak theta sag/cor/ax {r['peak_theta'] * 1e3:6.2f}/"
            f"{r.get('peak_theta_coronal', 0.0) * 1e3:.2f}/{r.get('peak_theta_axial', 0.0) * 1e3:.2f} mrad"
            f"  combined {r.get('peak_theta_combined', 0.0) * 1e3:6.2f} ({r.get('dominant_plane', '')})  "
            f"at_risk={'YES' if r['at_risk'] else 'no '}  risk {r['risk']:.2f}  "
            f"BrIC {r['bric']:.3f}  DAMAGE {r['damage']:.3f}  HIC15 {r['hic15']:.1f}"
            + ("" if r["impact_complete"] and not r["impact_incomplete"] else "  (incomplete)"))
    lines += ["```"] + summary + ["```", "", "## Whole recording", "",
                                  f"![overview](figures/{overview.name})", ""]
    for r in impacts[:MAX_IMPACT_FIGURES]:
        png = fig_dir / f"{name}_impact{r['impact_id']}.png"
        plot_impact(out, r["impact_id"], png, theta_threshold, title=f"{name}: impact {r['impact_id']}")
        lines += [f"## Impact {r['impact_id']}", "", f"![impact {r['impact_id']}](figures/{png.name})", ""]
    path = Path(outdir) / f"{name}_report.md"
    write_text_atomic(path, "\n".join(lines) + "\n")
    return path, summary
