"""evaluation/raster.py, the report's Pillow plotter: its ticks against matplotlib's (the
code the report's figures were drawn with before), dashes and pixel positions against
their analytic values, clipping, and a one-sample peak in a 50 s overview."""

import numpy as np
import pytest
from PIL import Image

from brain_motion_node.evaluation import raster
from brain_motion_node.evaluation.raster import Figure, _dash, nice_ticks, tick_labels
from brain_motion_node.evaluation.report import plot_states


def _mpl_ticks(fig_size, rect, xlim, ylim):
    """matplotlib's visible ticks and labels of an axes with this geometry and limits."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure as MFigure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    fig = MFigure(figsize=fig_size, dpi=90)
    FigureCanvasAgg(fig)
    l, b, r, t = rect
    ax = fig.add_axes((l, b, r - l, t - b))
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    fig.canvas.draw()
    out = []
    for axis, lim in ((ax.xaxis, xlim), (ax.yaxis, ylim)):
        locs = axis.get_majorticklocs()
        eps = 1e-10 * (lim[1] - lim[0])
        keep = (locs >= lim[0] - eps) & (locs <= lim[1] + eps)
        labels = [t.get_text() for t, k in zip(axis.get_ticklabels(), keep) if k]
        out.append((locs[keep], labels))
    return out


RANGES = [(-2.2, 46.1), (-0.05, 1.05), (-5.3, 9.1), (-2.5, 52.5), (0.12, 0.79), (0.0, 2.1),
          (0.0, 10.5), (-340.0, 340.0), (-10.3, 215.0), (0.07, 0.47), (37.0, 355.0),
          (-1e-3, 2e-3), (1.5, 1.6), (-0.4, 1.4)]


@pytest.mark.parametrize("geometry", [((9, 8), (0.09, 0.71, 0.9, 0.95)),      # an overview panel
                                      ((13, 3.2), (0.05, 0.17, 0.246, 0.9))])  # a distributions panel
def test_ticks_and_labels_are_matplotlibs(geometry):
    size, rect = geometry
    fig = Figure(*size)
    ax = fig.add_axes(rect)
    rng = np.random.default_rng(3)
    cases = [(RANGES[i], RANGES[-1 - i]) for i in range(len(RANGES))]
    cases += [tuple(sorted(rng.uniform(-1e3, 1e3, 2)) for _ in range(2)) for _ in range(20)]
    for xlim, ylim in cases:
        ax.xlim, ax.ylim = xlim, ylim
        (mx, mxl), (my, myl) = _mpl_ticks(size, rect, xlim, ylim)
        ours_x, ours_y = ax._ticks(0), ax._ticks(1)
        assert np.allclose(ours_x, mx, rtol=0, atol=1e-9 * (xlim[1] - xlim[0])), (xlim, ours_x, mx)
        assert np.allclose(ours_y, my, rtol=0, atol=1e-9 * (ylim[1] - ylim[0])), (ylim, ours_y, my)
        # labels: matplotlib's ScalarFormatter where it uses no offset or scientific notation
        if all(abs(v) < 1e4 for v in (*xlim, *ylim)) and min(xlim[1] - xlim[0], ylim[1] - ylim[0]) > 1e-2:
            assert tick_labels(ours_x) == mxl, (xlim, mxl)
            assert tick_labels(ours_y) == myl, (ylim, myl)


def test_nice_ticks_steps():
    assert nice_ticks(0.0, 1.0, 5).tolist() == pytest.approx([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    assert nice_ticks(-5.0, 9.0, 7).tolist() == pytest.approx([-4, -2, 0, 2, 4, 6, 8])
    assert nice_ticks(0.0, 45.0, 7).tolist() == pytest.approx([0, 10, 20, 30, 40])
    assert tick_labels(np.array([-2.5, 0.0, 2.5])) == ["\u22122.5", "0.0", "2.5"]


def test_dashes():
    # 100 px, 4 on 6 off: dashes [0, 4], [10, 14] ... [90, 94]
    d = _dash(np.array([[0.0, 0.0], [100.0, 0.0]]), 4.0, 6.0)
    assert [p[:, 0].tolist() for p in d] == [[10.0 * k, 10.0 * k + 4] for k in range(10)]
    # a corner inside a dash stays a vertex of it; a dash is cut at the end of the line
    d = _dash(np.array([[0.0, 0.0], [12.0, 0.0], [12.0, 9.0]]), 4.0, 6.0)
    assert [p.tolist() for p in d] == [[[0, 0], [4, 0]], [[10, 0], [12, 0], [12, 2]],
                                       [[12, 8], [12, 9]]]


def _rgb(img):
    return np.asarray(img.convert("RGB")).astype(int)


def test_pixels_where_the_data_say_and_clipped_to_the_axes(tmp_path):
    fig = Figure(4, 3, dpi=100)  # 400 x 300 px
    ax = fig.add_axes((0.25, 0.2, 0.75, 0.8))  # x 100..300 px, y 60..240 px (top down)
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 10)
    ax.plot([-5, 15], [5, 5], color="r", lw=1.0)        # crosses both sides of the frame
    ax.plot([2.5, 2.5], [-5, 15], color="C2", lw=1.0)  # vertical, beyond top and bottom
    png = tmp_path / "x.png"
    fig.save(png)
    im = _rgb(Image.open(png))
    assert im.shape == (300, 400, 3)
    red = (im[:, :, 0] > 200) & (im[:, :, 1] < 120) & (im[:, :, 2] < 120)
    rows, cols = np.nonzero(red)
    assert set(rows) <= {149, 150, 151}           # y = 5: 240 - 0.5 * 180 = 150
    assert cols.min() >= 100 and cols.max() <= 301  # clipped to the axes
    green = (im[:, :, 1] > 120) & (im[:, :, 0] < 100) & (im[:, :, 2] < 100)
    rows, cols = np.nonzero(green)
    assert set(cols) <= {149, 150, 151}           # x = 2.5: 100 + 0.25 * 200 = 150
    assert rows.min() >= 60 and rows.max() <= 241
    assert not list(tmp_path.glob("x*partial*"))


def test_a_one_sample_peak_in_a_50_s_overview(tmp_path):
    # 200 000 samples drawn in ~656 px columns: the spike's column reaches its value
    n = 200_000
    t = 1.0 + np.arange(n) * 2.5e-4
    z = np.zeros(n)
    w = z.copy()
    w[123_457] = 10.0
    arr = {"t": t, "skull_angular_velocity": w, "skull_angular_acceleration": z,
           "theta": z, "theta_variance": z}
    png = tmp_path / "o.png"
    plot_states(arr, png, float("nan"), "peak")
    im = _rgb(Image.open(png))
    c0 = np.array([int(raster.COLORS["C0"][i:i + 2], 16) for i in (1, 3, 5)])
    blue = np.abs(im - c0).sum(axis=2) < 60
    # first panel: figure 8 in at 90 dpi, panel top at 0.05 of 720 px, height 0.88 / 3.24
    top = round(0.05 * 720)
    height = 0.88 / (3 + 2 * 0.12) * 720
    rows, cols = np.nonzero(blue[: int(top + height)])
    # y range -0.5 .. 10.5 (5 % margins): the peak 0.5 / 11 of the height below the top
    assert abs(rows.min() - (top + 0.5 / 11 * height)) <= 2
    x_peak = 0.09 * 810 + (t[123_457] - 1.0 + 0.05 * (t[-1] - 1.0)) / (1.1 * (t[-1] - 1.0)) * 0.81 * 810
    assert abs(cols[rows == rows.min()].mean() - x_peak) <= 2


def test_degenerate_inputs_still_draw(tmp_path):
    # NaN runs (a gap in a trace), a constant trace, no risk records, a single impact,
    # an infinite threshold (not drawn): every figure is written and has its size
    from brain_motion_node.evaluation.report import plot_distributions
    n = 400
    t = np.arange(n) * 1e-3
    w = np.sin(t * 50)
    w[100:150] = np.nan
    arr = {"t": t, "skull_angular_velocity": w, "skull_angular_acceleration": np.full(n, 2.0),
           "theta": np.zeros(n), "theta_variance": np.full(n, np.nan)}
    plot_states(arr, tmp_path / "s.png", float("inf"), "degenerate")
    imp = {"peak_theta_combined_rad": 0.1, "peak_theta_rad": 0.1, "bric": 0.2, "damage": 0.3,
           "at_risk": True}
    plot_distributions([imp], tmp_path / "d.png", 0.3)
    assert Image.open(tmp_path / "s.png").size == (810, 720)
    assert Image.open(tmp_path / "d.png").size == (1170, 288)


def test_best_legend_keeps_off_the_data(tmp_path):
    """legend(loc="best"): the first corner of matplotlib's order that hides the fewest line
    points. A peak under the upper right corner sends the legend to the upper left; data high
    across the panel, to a lower corner; and matplotlib picks the same corner."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def frame_pixels(im, box):  # the legend's grey outline (204, 204, 204) inside box
        x0, y0, x1, y1 = box
        sub = im[y0:y1, x0:x1]
        return int(np.count_nonzero((np.abs(sub.astype(int) - 204) <= 6).all(axis=2)))

    x = np.linspace(0.0, 6.0, 601)
    peak = np.exp(-((x - 4.6) / 0.05) ** 2)
    cases = {"upper left": (peak, 0 * x),  # a late peak: not upper right
             "lower left": (1.05 + 0.02 * peak, 1.0 + 0 * x)}  # data along the top: a lower corner
    for want, (y1, y2) in cases.items():
        fig = Figure(6.0, 3.0, dpi=90)
        ax = fig.add_axes((0.1, 0.1, 0.95, 0.95))
        ax.set_ylim(-0.1, 1.1)
        ax.plot(x, y1, color="C2", label="theta_b sagittal (about y)")
        ax.plot(x, y2, color="C4", label="theta_b coronal (about x)")
        ax.legend(loc="best")
        png = tmp_path / "best.png"
        fig.save(png)
        im = np.asarray(Image.open(png).convert("RGB"))
        H, W = im.shape[:2]
        quads = {"upper left": (0, 0, W // 2, H // 2), "upper right": (W // 2, 0, W, H // 2),
                 "lower left": (0, H // 2, W // 2, H), "lower right": (W // 2, H // 2, W, H)}
        counts = {k: frame_pixels(im, v) for k, v in quads.items()}
        assert max(counts, key=counts.get) == want, counts
        f, a = plt.subplots(figsize=(6.0, 3.0))
        a.set_ylim(-0.1, 1.1)
        a.plot(x, y1, label="theta_b sagittal (about y)")
        a.plot(x, y2, label="theta_b coronal (about x)")
        leg = a.legend(loc="best", fontsize=8)
        f.canvas.draw()
        bb = leg.get_window_extent()
        fw, fh = f.canvas.get_width_height()
        mpl = ("upper" if bb.y0 > fh / 2 else "lower") + (" left" if bb.x1 < fw / 2 else " right")
        plt.close(f)
        assert mpl == want, (mpl, want)
