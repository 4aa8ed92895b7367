"""Reports: markdown with PNG plots, from output bags (``/brain/state``, ``/brain/injury_risk``).

Used by ``brain-motion live`` (one bag recorded from the live node) and by
``brain-motion evaluate`` (many bags). Per impact: skull angular velocity and
acceleration (sagittal), theta_b of the three planes (sagittal, coronal, axial) with their
2-sigma bands and the flag threshold, and the risk value with the flag; across impacts:
distributions of the flag's combined rotation, BrIC, DAMAGE and the flag rate. The
evaluation's figures are drawn in its workers from the states in memory (decimated
traces, bounded ``FigureData`` when streaming), an overview per bag and the flagged
impacts by default. They are drawn with :mod:`.raster` (Pillow), not matplotlib: its
import and axes cost most of a whole evaluate's report (docs/performance.md, "Fifth pass").
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_file, write_text_atomic


MAX_IMPACT_FIGURES = 40


def save_png(fig, png: Path, dpi: int = 90) -> None:
    """A matplotlib figure (the identification reports' figures; this module's own are
    drawn with raster.py), atomically: an interrupted run never leaves a half-written PNG
    under its final name."""
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(png, "wb", partial_name=png.stem + ".partial.png") as fh:
        fig.savefig(fh, format="png", dpi=dpi)


def load_outputs(path) -> dict:
    """Decode an output bag into arrays: state fields by stamp, risk records."""
    # here, not at import: the figure worker (figure_worker.py) needs no bag reader
    from ..io import cdr
    from ..io.bags import RISK_TOPIC, RISK_TYPE, STATE_TOPIC, STATE_TYPE, ReadReport, read_messages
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


def envelope(t, columns, max_points: int):
    """Decimate traces for drawing: with more than ``max_points`` samples, each of
    ``max_points // 2`` bins of consecutive samples becomes its minimum and its maximum
    (in time order), so peaks survive (a plain stride would miss a 1-ms spike). Returns
    ``(t, [column, ...])``; short traces are returned as they are."""
    n = len(t)
    if n <= max_points or max_points < 4:
        return t, list(columns)
    bins = max_points // 2
    edges = np.linspace(0, n, bins + 1).astype(np.int64)
    starts = edges[:-1]
    t2 = np.repeat(t[starts], 2)
    out = []
    for y in columns:
        lo = np.minimum.reduceat(y, starts)
        hi = np.maximum.reduceat(y, starts)
        pair = np.empty(2 * bins)
        pair[0::2], pair[1::2] = lo, hi
        out.append(pair)
    return t2, out


#: the planes drawn in the theta_b panel: (state field, its variance, label, colour)
PLANES = (("theta", "theta_variance", "sagittal (about y)", "C2"),
          ("theta_coronal", "theta_variance_coronal", "coronal (about x)", "C4"),
          ("theta_axial", "theta_variance_axial", "axial (about z)", "C5"))


_DPI = 90
_STATES_SIZE = (9, 8)  # in, the figure of plot_states; its axes from _STATES_LEFT to _STATES_RIGHT
_STATES_LEFT, _STATES_RIGHT = 0.09, 0.9


def plot_states(arr: dict, png: Path, theta_threshold: float, title: str, risks=(),
                t_window=None, max_points: int | None = None) -> None:
    """Skull kinematics, theta_b of the three planes with their 2-sigma bands and the flag
    threshold, and the risk with the flag, over ``t_window`` (s) or everything in ``arr``
    (arrays ``t`` in s, ``theta``, ``theta_variance``, ``skull_angular_velocity``,
    ``skull_angular_acceleration``, and the planes' ``theta_coronal`` ... where present).
    ``risks``: InjuryRisk dicts (``stamp_ns``, ``risk``, ``at_risk``). Long traces are
    drawn decimated (:func:`envelope`), by default to a min and a max per pixel column of
    the axes (what a wider trace would draw there: every peak stays)."""
    t = arr["t"]
    if len(t) == 0:
        return
    if t_window is not None:
        sel = (t >= t_window[0]) & (t <= t_window[1])
    else:
        sel = slice(None)
    ts = t[sel]
    if len(ts) == 0:
        return
    tref = ts[0]
    long = ts[-1] - tref > 5.0
    scale, unit = (1.0, "s") if long else (1e3, "ms")
    planes, cols = [], [arr["skull_angular_velocity"][sel], arr["skull_angular_acceleration"][sel]]
    for key, var, name, col in PLANES:
        if key not in arr:
            continue
        th = arr[key][sel]
        if key + "_lo" in arr:  # an overview already reduced (FigureData): the band as such
            lo, hi = arr[key + "_lo"][sel], arr[key + "_hi"][sel]
        else:
            sd = np.sqrt(np.maximum(arr[var][sel], 0.0))
            lo, hi = th - 2 * sd, th + 2 * sd
        planes.append((key, name, col))
        cols += [lo, hi, th]
    if max_points is None:
        max_points = 2 * round((_STATES_RIGHT - _STATES_LEFT) * _STATES_SIZE[0] * _DPI)
    tt, dec = envelope((ts - tref) * scale, cols, max_points)
    w, al = dec[0], dec[1]
    # drawn with raster.py (Pillow), not matplotlib: a fifth of evaluate's CPU (raster.py)
    from .raster import Figure
    fig = Figure(*_STATES_SIZE, dpi=_DPI)
    ax = fig.grid(3, 1, left=_STATES_LEFT, right=_STATES_RIGHT, bottom=0.07, top=0.95, hspace=0.12,
                  sharex=True)
    ax[0].plot(tt, w, color="C0", lw=0.9, label="omega_y (rad/s)")
    ax0b = ax[0].twinx()
    ax0b.plot(tt, al / 1e3, color="C1", lw=0.7, label="alpha_y (krad/s^2)")
    ax[0].set_ylabel("skull omega_y [rad/s]", color="C0")
    ax0b.set_ylabel("skull alpha_y [krad/s^2]", color="C1")
    ax[0].set_title(title)
    for i, (key, name, col) in enumerate(planes):  # raster.py draws bands below lines
        th_lo, th_hi, th_c = dec[2 + 3 * i: 5 + 3 * i]
        ax[1].plot(tt, th_c * 1e3, color=col, lw=0.9 if long else 1.2, label=f"theta_b {name}")
        ax[1].fill_between(tt, th_lo * 1e3, th_hi * 1e3, color=col, alpha=0.2,
                           label="±2 sigma" if key == "theta" else None)
    if math.isfinite(theta_threshold):
        for sgn in (1, -1):
            ax[1].axhline(sgn * theta_threshold * 1e3, color="r", ls="--", lw=0.8,
                          label="flag threshold (combined rotation)" if sgn == 1 else None)
    ax[1].set_ylabel("theta_b [mrad]")
    ax[1].legend(loc="best", fontsize=8)  # not over the peak of a late impact (the overview)
    t0, t1 = ts[0], ts[-1]
    rs = [r for r in risks if t0 <= r["stamp_ns"] * 1e-9 <= t1]
    if rs:
        rt = (np.array([r["stamp_ns"] for r in rs]) * 1e-9 - tref) * scale
        ax[2].step(rt, [r["risk"] for r in rs], color="C3", label="risk")
        ax[2].step(rt, [1.0 if r["at_risk"] else 0.0 for r in rs], color="k",
                   lw=0.8, ls=":", label="at_risk")
        ax[2].legend(loc="upper left", fontsize=8)
    ax[2].set_ylim(-0.05, 1.05)
    ax[2].set_ylabel("risk / flag")
    ax[2].set_xlabel(f"time [{unit}] from {tref:.3f} s"
                     + (" (traces drawn as min/max per bin)" if len(tt) < len(ts) else ""))
    fig.save(png)


def impact_window(t, impact_id_col, impact_id: int):
    """(t0, t1) in s around an impact's samples: 30 ms before, 50 ms after; None if none."""
    idx = np.flatnonzero(impact_id_col == impact_id)
    if len(idx) == 0:
        return None
    return t[idx[0]] - 0.03, t[idx[-1]] + 0.05


def plot_impact(out: dict, impact_id: int, png: Path, theta_threshold: float, t_window=None,
                title: str = "") -> None:
    """Skull kinematics, theta_b and risk of one impact (or the whole bag if impact_id == 0)."""
    t = out["t"]
    if len(t) == 0:
        return
    if impact_id:
        w = impact_window(t, out["impact_id"], impact_id)
        if w is None:
            return
    else:
        w = (t[0], t[-1])
    if t_window is not None:
        w = t_window
    rs = [r for r in out["risks"] if not impact_id or r["impact_id"] == impact_id]
    plot_states(out, png, theta_threshold, title or f"impact {impact_id}", rs, w)


def plot_distributions(impacts: list[dict], png: Path, theta_threshold: float) -> None:
    from .raster import Figure  # Pillow, not matplotlib (raster.py)
    fig = Figure(13, 3.2, dpi=_DPI)
    ax = fig.grid(1, 4, left=0.05, right=0.98, bottom=0.17, top=0.9, wspace=0.25)
    pt = np.array([i.get("peak_theta_combined_rad", i["peak_theta_rad"]) for i in impacts]) * 1e3
    ax[0].hist(pt, bins=20, color="C2")
    if math.isfinite(theta_threshold):
        ax[0].axvline(theta_threshold * 1e3, color="r", ls="--", label="threshold")
        ax[0].legend(loc="upper left", fontsize=8)
    ax[0].set_xlabel("combined rotation of the 3 planes [mrad]")
    ax[0].set_ylabel("impacts")
    ax[1].hist([i["bric"] for i in impacts], bins=20, color="C0")
    ax[1].set_xlabel("BrIC")
    ax[2].hist([i["damage"] for i in impacts], bins=20, color="C1")
    ax[2].set_xlabel("DAMAGE")
    n = len(impacts)
    k = sum(1 for i in impacts if i["at_risk"])
    ax[3].categories(["not at risk", "at risk"], [n - k, k], color=["C7", "C3"])
    ax[3].set_title(f"flag rate {k}/{n}")
    fig.save(png)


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


def state_arrays(states, columns=None) -> dict:
    """StateRecords -> the arrays :func:`load_outputs` gives (t in s, one per field).
    ``columns``: ``fastwrite.state_columns(states)`` if the caller has them already."""
    from ..core.pipeline import StateRecord
    if columns is None:
        from ..io.fastwrite import state_columns
        columns = state_columns(states)
    stamps, flat, impact_ids = columns
    out = {name: flat[:, i] for i, name in enumerate(StateRecord._fields)}
    # the int fields exactly (stamps need int64)
    out["stamp_ns"] = stamps
    out["impact_id"] = impact_ids
    out["t"] = out["stamp_ns"] * 1e-9
    return out


_FIG_KEYS = ("t", "theta", "theta_variance", "theta_coronal", "theta_variance_coronal",
             "theta_axial", "theta_variance_axial", "skull_angular_velocity",
             "skull_angular_acceleration", "impact_id")


class FigureData:
    """What the report's figures need of a bag evaluated piece by piece, in bounded
    memory: the samples around impacts (from 30 ms before an impact's first sample to
    50 ms after its last, as :func:`impact_window` draws them) and a min/max overview
    of the whole bag (at most ``2 * max_bins`` points per trace), plus the risk records."""

    BEFORE_S, AFTER_S = 0.03, 0.05

    def __init__(self, max_bins: int = 4096, bin_samples: int = 16):
        self.max_bins = max_bins
        self._b = bin_samples
        self._kept: list[dict] = []
        self._carry = None
        self._last_imp_t = -np.inf
        self._ov: list[dict] = []   # per piece: reduced bins
        self._ov_rest = None        # samples of an unfinished bin
        self._n_bins = 0
        self.risks: list[dict] = []

    def add(self, states, risks, columns=None) -> None:
        """One piece's StateRecords and ``(after, log_ns, RiskRecord)``; ``columns``:
        ``fastwrite.state_columns(states)`` if the caller has them already."""
        self.risks += [{"stamp_ns": r.stamp_ns, "risk": r.risk, "at_risk": r.at_risk,
                        "impact_id": r.impact_id} for _a, _t, r in risks]
        if not states:
            return
        a = state_arrays(states, columns)
        a = {k: a[k] for k in _FIG_KEYS}
        self._add_overview(a)
        self._add_windows(a, final=False)

    @staticmethod
    def _cat(x, y):
        if x is None:
            return y
        return {k: np.concatenate([x[k], y[k]]) for k in y}

    def _add_windows(self, a, final: bool) -> None:
        b = self._cat(self._carry, a) if a is not None else self._carry
        self._carry = None
        if b is None or len(b["t"]) == 0:
            return
        t = b["t"]
        imp = b["impact_id"] != 0
        it = np.sort(t[imp])
        keep = imp.copy()
        if len(it):
            # an impact sample at most AFTER_S before, or BEFORE_S after, each sample
            j = np.searchsorted(it, t, side="right")
            prev_t = np.where(j > 0, it[np.maximum(j - 1, 0)], -np.inf)
            k = np.searchsorted(it, t, side="left")
            next_t = np.where(k < len(it), it[np.minimum(k, len(it) - 1)], np.inf)
            keep |= (t - prev_t <= self.AFTER_S) | (next_t - t <= self.BEFORE_S)
        keep |= t - self._last_imp_t <= self.AFTER_S
        if len(it):
            self._last_imp_t = max(self._last_imp_t, float(it[-1]))
        if not final:  # the last BEFORE_S may still get an impact after it
            undecided = t > t[-1] - self.BEFORE_S
            self._carry = {k: v[undecided] for k, v in b.items()}
            keep &= ~undecided
        if keep.any():
            self._kept.append({k: v[keep] for k, v in b.items()})

    def _add_overview(self, a) -> None:
        a = self._cat(self._ov_rest, a)
        n = len(a["t"])
        m = n // self._b * self._b
        self._ov_rest = {k: v[m:] for k, v in a.items()} if m < n else None
        if m:
            self._ov.append(self._reduce({k: v[:m] for k, v in a.items()}, self._b))
            self._n_bins += m // self._b
        while self._n_bins > self.max_bins:  # twice as coarse: pairs of bins become one
            merged = self._merge_pairs(self._cat_all(self._ov))
            self._ov = [merged]
            self._n_bins = len(merged["t"])
            self._b *= 2

    @staticmethod
    def _reduce(a, b) -> dict:
        n = len(a["t"]) // b
        cols = {k: a[k] for k, _v, _n, _c in PLANES}
        cols["skull_angular_velocity"] = a["skull_angular_velocity"]
        cols["skull_angular_acceleration"] = a["skull_angular_acceleration"]
        out = {"t": a["t"][::b][:n]}
        for k, v in cols.items():
            r = v[: n * b].reshape(n, b)
            out[k + "_min"], out[k + "_max"] = r.min(axis=1), r.max(axis=1)
        for k, var, _n, _c in PLANES:  # each plane's 2-sigma band, its outer edges
            sd = np.sqrt(np.maximum(a[var], 0.0))
            out[k + "_lo"] = (a[k] - 2 * sd)[: n * b].reshape(n, b).min(axis=1)
            out[k + "_hi"] = (a[k] + 2 * sd)[: n * b].reshape(n, b).max(axis=1)
        return out

    @staticmethod
    def _merge_pairs(o) -> dict:
        n = len(o["t"]) // 2 * 2
        out = {"t": o["t"][:n:2]}
        for k, v in o.items():
            if k == "t":
                continue
            pair = v[:n].reshape(-1, 2)
            out[k] = pair.min(axis=1) if k.endswith(("_min", "_lo")) else pair.max(axis=1)
        if len(o["t"]) > n:  # an odd last bin stays as it is
            out = {k: np.append(out[k], o[k][-1]) for k in out}
        return out

    def _cat_all(self, parts) -> dict:
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def arrays(self) -> tuple:
        """(arrays of the samples around impacts, risk dicts), after the last piece."""
        self._add_windows(None, final=True)
        if not self._kept:
            empty = {k: np.zeros(0, np.int64 if k == "impact_id" else float) for k in _FIG_KEYS}
            return empty, self.risks
        return self._cat_all(self._kept), self.risks

    def overview(self) -> dict:
        """The whole bag for the overview figure: per bin its min and max (in that order)
        of each trace, the theta band's outer edges, as :func:`plot_states` draws them."""
        parts = list(self._ov)
        if self._ov_rest is not None and len(self._ov_rest["t"]):
            r = self._ov_rest
            parts.append(self._reduce(r, len(r["t"])))
        traces = [k for k, _v, _n, _c in PLANES] + ["skull_angular_velocity",
                                                     "skull_angular_acceleration"]
        if not parts:
            out = {k: np.zeros(0) for k in ["t"] + traces}
            for k, var, _n, _c in PLANES:
                out[k + "_lo"] = out[k + "_hi"] = out[var] = np.zeros(0)
            return out
        o = self._cat_all(parts)
        out = {"t": np.repeat(o["t"], 2)}
        for k in traces:
            v = np.empty(2 * len(o["t"]))
            v[0::2], v[1::2] = o[k + "_min"], o[k + "_max"]
            out[k] = v
        for k, var, _n, _c in PLANES:
            out[k + "_lo"] = np.repeat(o[k + "_lo"], 2)
            out[k + "_hi"] = np.repeat(o[k + "_hi"], 2)
            out[var] = np.zeros(len(out["t"]))
        return out


def impacts_to_plot(impacts: list[dict], mode: str) -> list[dict]:
    """The impacts a report draws: the flagged ones (``mode`` "flagged", the default) or
    all (``"all"``), at most MAX_IMPACT_FIGURES, flagged first; none for ``"none"``."""
    if mode == "none":
        return []
    chosen = [s for s in impacts if s["at_risk"]] + \
        ([s for s in impacts if not s["at_risk"]] if mode == "all" else [])
    return chosen[:MAX_IMPACT_FIGURES]


def plot_bag_figures(arr: dict, risks: list[dict], impacts: list[dict], fig_dir: Path,
                     name: str, theta_threshold: float, mode: str, overview: dict | None = None,
                     only_impacts=None, overview_figure: bool = True) -> dict:
    """An evaluated bag's figures: the overview (decimated) and the chosen impacts.
    ``arr``: state arrays as :func:`load_outputs` gives them. Returns the PNG paths:
    ``{"overview": path, "impacts": {"<impact_id>": path}}``. ``only_impacts`` (a set of
    impact ids) and ``overview_figure``: draw only part of them (figure_worker.py shares
    a bag's figures between two processes)."""
    fig_dir = Path(fig_dir)
    out = {"mode": mode, "overview": "", "impacts": {}}
    if len(arr["t"]) == 0 and (overview is None or len(overview["t"]) == 0):
        return out
    if overview_figure:
        ov = fig_dir / f"{name}_overview.png"
        plot_states(overview if overview is not None else arr, ov, theta_threshold,
                    f"{name}: whole bag", risks)
        out["overview"] = str(ov)
    for s in impacts_to_plot(impacts, mode):
        if only_impacts is not None and s["impact_id"] not in only_impacts:
            continue
        w = impact_window(arr["t"], arr["impact_id"], s["impact_id"])
        if w is None:
            continue
        png = fig_dir / f"{name}_impact{s['impact_id']}.png"
        plot_states(arr, png, theta_threshold, f"{name}: impact {s['impact_id']}"
                    + (" (flagged)" if s["at_risk"] else ""),
                    [r for r in risks if r["impact_id"] == s["impact_id"]], w)
        out["impacts"][str(s["impact_id"])] = str(png)
    return out


def plot_bag_from_output(b: dict, fig_dir: Path, theta_threshold: float, mode: str) -> dict:
    """:func:`plot_bag_figures` from an output bag (for summary entries without figures)."""
    out = load_outputs(b["output"])
    return plot_bag_figures(out, out["risks"], b["impacts"], fig_dir, b["bag"], theta_threshold, mode)


def distributions_key(impacts: list[dict], png: Path, theta_threshold: float) -> tuple:
    """Everything :func:`plot_distributions` draws from: equal keys, the same figure."""
    return (str(png), float(theta_threshold),
            tuple((float(i.get("peak_theta_combined_rad", i["peak_theta_rad"])), float(i["bric"]),
                   float(i["damage"]), bool(i["at_risk"])) for i in impacts))


def write_evaluation_report(summary: dict, outdir: Path, distributions_drawn=None) -> Path:
    """report.md + PNGs for an ``evaluate`` run. ``distributions_drawn``: the
    :func:`distributions_key` of a distributions figure already drawn (figure_worker.py);
    it is drawn again unless that key is this summary's."""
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
        png = fig_dir / "distributions.png"
        if distributions_drawn is None or distributions_drawn != distributions_key(impacts, png, thr):
            plot_distributions(impacts, png, thr)
        lines += ["## Across impacts", "", "![distributions](figures/distributions.png)", ""]
        lines += ["## Impacts", ""] + _impact_table(impacts, True) + [""]
    # the figures were drawn by the worker that evaluated each bag (evaluate.plot_bag):
    # an overview of the whole bag, and the flagged impacts (or all, on request)
    mode = summary.get("plot_impacts", "flagged")
    shown = 0
    for b in summary["bags"]:
        if "error" in b:
            continue
        figs = b.get("figures")
        if figs is None or figs.get("pending") or (mode == "all" and figs.get("mode") != "all") or not all(
                Path(f).exists() for f in [figs.get("overview") or "", *figs.get("impacts", {}).values()]
                if f):
            # evaluated (resumed) without these figures: draw them from its output bag
            figs = plot_bag_from_output(b, fig_dir, thr, mode)
        if figs.get("overview"):
            lines += [f"### {b['bag']}: whole bag", "",
                      f"![{b['bag']} overview](figures/{Path(figs['overview']).name})", ""]
        for s in b["impacts"]:
            png = figs.get("impacts", {}).get(str(s["impact_id"]))
            if not png:
                continue
            lines += [f"### {b['bag']}, impact {s['impact_id']}"
                      + (" (flagged)" if s["at_risk"] else ""), "",
                      f"![{b['bag']} impact {s['impact_id']}](figures/{Path(png).name})", ""]
            shown += 1
    if len(impacts) > shown:
        lines.append(f"({len(impacts) - shown} impact(s) not plotted: "
                     + ("only flagged impacts are plotted by default; `brain-motion evaluate "
                        "--plot-impacts all` plots every one" if mode == "flagged" else
                        f"at most {MAX_IMPACT_FIGURES} per bag")
                     + "; see summary.csv)")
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
