"""A small line/band/bar plotter that draws the report's figures straight into a PNG with
Pillow, without matplotlib.

Why: the evaluation report's default figures (an overview per bag, the flagged impacts,
the distributions) are a fixed set of line, band, step and bar panels. matplotlib costs
~0.4-0.45 s of CPU to import and ~0.15-0.2 s per figure (its axes and tick objects, not the
data: docs/performance.md, "Fifth pass"), which was half the CPU of a whole ``brain-motion
evaluate``. Pillow (already a dependency of matplotlib) imports in ~0.03 s and draws these
panels in a few tens of ms.

What it draws is what the report's matplotlib code drew: axes with a frame, "nice" ticks
(steps 1, 2, 2.5, 5 x 10^k, as matplotlib's MaxNLocator) and tick labels, axis labels,
titles, lines (solid, dashed, dotted), translucent bands, horizontal lines, post steps,
bars, histograms, a twin y axis and legends, in matplotlib's default colours and the
DejaVu Sans font it ships. Anti-aliasing: everything is drawn at ``SUPERSAMPLE`` times the
resolution and reduced by box averaging (text is anti-aliased by FreeType as well).
Data are clipped to their axes (each panel's data are drawn into its own crop).
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

#: matplotlib's default colour cycle ("tab10") and the single-letter colours used here
COLORS = {"C0": "#1f77b4", "C1": "#ff7f0e", "C2": "#2ca02c", "C3": "#d62728", "C4": "#9467bd",
          "C5": "#8c564b", "C6": "#e377c2", "C7": "#7f7f7f", "C8": "#bcbd22", "C9": "#17becf",
          "r": "#ff0000", "k": "#000000"}
SUPERSAMPLE = 2
PNG_COMPRESS_LEVEL = 1
_MARGIN = 0.05  # data margins of an autoscaled axis (matplotlib's axes.xmargin/ymargin)
_DASHES = {"--": (3.7, 1.6), ":": (1.0, 1.65)}  # in line widths (matplotlib's lines.*_pattern)


def _rgb(color: str) -> tuple:
    c = COLORS.get(color, color).lstrip("#")
    return tuple(int(c[i:i + 2], 16) for i in (0, 2, 4))


@lru_cache(maxsize=None)
def _font_path() -> str:
    """DejaVu Sans, the font matplotlib draws with (its own copy, found without importing it)."""
    import importlib.util
    spec = importlib.util.find_spec("matplotlib")
    for d in (spec.submodule_search_locations or []) if spec else []:
        p = Path(d) / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
        if p.exists():
            return str(p)
    return ""


@lru_cache(maxsize=None)
def _font(px: int):
    from PIL import ImageFont
    path = _font_path()
    if path:
        try:
            return ImageFont.truetype(path, px)
        except OSError:
            pass  # unreadable: Pillow's own font
    return ImageFont.load_default(px)


def nice_ticks(lo: float, hi: float, max_ticks: int) -> np.ndarray:
    """Ticks at multiples of the smallest step in (1, 2, 2.5, 5) x 10^k that gives at most
    ``max_ticks`` intervals over [lo, hi] (matplotlib's MaxNLocator rule), within [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return np.array([lo]) if math.isfinite(lo) else np.zeros(0)
    raw = (hi - lo) / max(max_ticks, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        step = m * mag
        if step >= raw * (1 - 1e-9):
            break
    first = math.ceil(lo / step - 1e-9) * step
    n = int(math.floor((hi - first) / step + 1e-9)) + 1
    ticks = first + step * np.arange(max(n, 0))
    ticks[np.abs(ticks) < step * 1e-9] = 0.0
    return ticks


def tick_labels(ticks) -> list[str]:
    """As few decimals as the ticks' step needs (0, 0.5, 1.0 ... 2.5, 5.0, 7.5)."""
    if len(ticks) < 2:
        return [f"{t:g}" for t in ticks]
    step = float(np.min(np.diff(ticks)))
    dec = 0
    while dec < 6 and abs(round(step * 10 ** dec) - step * 10 ** dec) > 1e-6 * 10 ** dec:
        dec += 1
    return [f"{t:.{dec}f}".replace("-", "\u2212") for t in ticks]


def _dash(points: np.ndarray, on: float, off: float) -> list[np.ndarray]:
    """Split a polyline (N x 2, px) into its dashes: ``on`` px drawn, ``off`` px skipped
    (from the start, as matplotlib's dash offset 0). Vectorized: a dotted line across a
    figure has hundreds of dashes."""
    seg = np.diff(points, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    total = cum[-1]
    if total <= 0:
        return [points[:1]]
    period = on + off
    s = np.arange(math.ceil(total / period)) * period
    e = np.minimum(s + on, total)
    # the polyline's own vertices inside a dash (a corner of a step, inside its dash)
    k = np.minimum((cum // period).astype(np.int64), len(s) - 1)
    inner = (cum > s[k]) & (cum < e[k])
    where = np.concatenate([s, cum[inner], e])
    kind = np.concatenate([np.zeros(len(s)), np.ones(int(inner.sum())), np.full(len(e), 2.0)])
    dash = np.concatenate([np.arange(len(s)), k[inner], np.arange(len(e))])
    order = np.lexsort((kind, where, dash))
    xy = np.column_stack([np.interp(where, cum, points[:, 0]), np.interp(where, cum, points[:, 1])])
    xy[len(s):len(s) + int(inner.sum())] = points[inner]
    xy, dash = xy[order], dash[order]
    cuts = np.flatnonzero(np.diff(dash)) + 1
    return np.split(xy, cuts)


#: the corners ``legend(loc="best")`` tries, in matplotlib's order
_BEST_ORDER = ("upper right", "upper left", "lower left", "lower right")


def _legend_origin(loc, l, t, r, b, w, h, fs):
    """Top-left corner of a ``w`` x ``h`` legend at ``loc`` in the frame (l, t, r, b)."""
    x0 = l + 0.5 * fs if loc.endswith("left") else r - 0.5 * fs - w
    y0 = t + 0.5 * fs if loc.startswith("upper") else b - 0.5 * fs - h
    return x0, y0


class Axes:
    """One panel: ``rect`` = (left, bottom, right, top) as fractions of the figure."""

    def __init__(self, fig: "Figure", rect, sharex: "Axes | None" = None, right: bool = False):
        self.fig = fig
        l, b, r, t = rect
        W, H = fig.size
        self.box = (round(l * W), round((1 - t) * H), round(r * W), round((1 - b) * H))
        self.items: list = []
        self.legend_items: list = []
        self.legend_loc = None
        self.xlim = self.ylim = None
        self.xlabel = self.ylabel = self.title = ""
        self.ylabel_color = "k"
        self.sharex = sharex
        self.right = right            # a twin: ticks and label on the right, no frame
        self.xtick_labels = True
        self.xcategories = None
        self.twins: list = []

    # --- data ---------------------------------------------------------------------------
    def plot(self, x, y, color="C0", lw=1.5, ls="-", label=None):
        self.items.append(("line", np.asarray(x, float), np.asarray(y, float), color, lw, ls))
        if label:
            self.legend_items.append(("line", color, lw, ls, label))

    def step(self, x, y, color="C0", lw=1.5, ls="-", label=None):
        """``where="post"``: each value holds until the next x."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        if len(x) > 1:
            x, y = np.repeat(x, 2)[1:], np.repeat(y, 2)[:-1]
        self.plot(x, y, color, lw, ls, label)

    def fill_between(self, x, lo, hi, color="C0", alpha=0.2, label=None):
        self.items.append(("band", np.asarray(x, float), np.asarray(lo, float),
                           np.asarray(hi, float), color, alpha))
        if label:
            self.legend_items.append(("patch", color, alpha, label))

    def axhline(self, y, color="k", lw=1.0, ls="-", label=None):
        self.items.append(("hline", float(y), color, lw, ls))
        if label:
            self.legend_items.append(("line", color, lw, ls, label))

    def axvline(self, x, color="k", lw=1.5, ls="-", label=None):
        self.items.append(("vline", float(x), color, lw, ls))
        if label:
            self.legend_items.append(("line", color, lw, ls, label))

    def bar(self, x0, x1, heights, color="C0"):
        """Bars from x0[i] to x1[i], 0 to heights[i]; ``color`` one or one per bar."""
        cols = color if isinstance(color, (list, tuple)) else [color] * len(heights)
        self.items.append(("bars", np.asarray(x0, float), np.asarray(x1, float),
                           np.asarray(heights, float), cols))

    def hist(self, values, bins=20, color="C0"):
        """numpy's histogram (matplotlib's: ``bins`` equal bins over the data's range)."""
        counts, edges = np.histogram(np.asarray(values, float), bins=bins)
        self.bar(edges[:-1], edges[1:], counts, color)

    def categories(self, names, heights, color):
        """A bar per name (width 0.8 at 0, 1, ...), the names as x tick labels."""
        x = np.arange(len(names), dtype=float)
        self.bar(x - 0.4, x + 0.4, heights, color)
        self.xcategories = list(names)

    # --- decorations --------------------------------------------------------------------
    def set_ylim(self, lo, hi):
        self.ylim = (float(lo), float(hi))

    def set_xlim(self, lo, hi):
        self.xlim = (float(lo), float(hi))

    def set_xlabel(self, s):
        self.xlabel = s

    def set_ylabel(self, s, color="k"):
        self.ylabel, self.ylabel_color = s, color

    def set_title(self, s):
        self.title = s

    def legend(self, loc="upper right", fontsize=8):
        """``loc``: a corner ("upper right", ..., "lower left") or "best" (the corner that
        hides the fewest points of the lines, as matplotlib's "best")."""
        self.legend_loc, self.legend_size = loc, fontsize

    def twinx(self) -> "Axes":
        tw = Axes(self.fig, (0, 0, 1, 1), sharex=self, right=True)
        tw.box = self.box
        self.twins.append(tw)
        return tw

    # --- limits -------------------------------------------------------------------------
    def _data_range(self, axis: int):
        lo, hi = math.inf, -math.inf
        sticky = set()
        for it in self.items:
            k = it[0]
            if k == "line":
                v = it[1 + axis]
            elif k == "band":
                v = it[1] if axis == 0 else np.concatenate([it[2], it[3]])
            elif k == "hline":
                if axis == 0:
                    continue
                v = np.array([it[1]])
            elif k == "vline":
                if axis == 1:
                    continue
                v = np.array([it[1]])
            else:  # bars: the baseline 0 is a sticky edge (no margin below it)
                v = np.concatenate([it[1], it[2]]) if axis == 0 else np.concatenate([[0.0], it[3]])
                if axis == 1:
                    sticky.add(0.0)
            v = v[np.isfinite(v)]
            if len(v):
                lo, hi = min(lo, float(v.min())), max(hi, float(v.max()))
        if not math.isfinite(lo):
            return (0.0, 1.0)
        if hi == lo:
            d = abs(lo) * 0.05 or 0.05
            return (lo - d, hi + d)
        m = (hi - lo) * _MARGIN
        return (lo if lo in sticky else lo - m, hi if hi in sticky else hi + m)

    def _limits(self):
        if self.sharex is not None:
            self.xlim = self.sharex._limits()[0] if self.xlim is None else self.xlim
        if self.xlim is None:
            self.xlim = self._data_range(0)
        if self.ylim is None:
            self.ylim = self._data_range(1)
        return self.xlim, self.ylim

    def _px(self, x, y):
        (x0, x1), (y0, y1) = self.xlim, self.ylim
        l, t, r, b = self.box
        s = self.fig.ss
        X = (l + (np.asarray(x) - x0) / (x1 - x0) * (r - l)) * s
        Y = (b - (np.asarray(y) - y0) / (y1 - y0) * (b - t)) * s
        return X, Y

    # --- drawing ------------------------------------------------------------------------
    def _lw(self, lw_pt):
        return max(1, round(lw_pt * self.fig.px_per_pt))

    def _polyline(self, draw, X, Y, color, lw, ls, ox, oy):
        ok = np.isfinite(X) & np.isfinite(Y)
        pts = np.column_stack([X - ox, Y - oy])
        # NaN breaks the line (as matplotlib draws it): one polyline per finite run
        edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.view(np.int8), [0]])))
        w = self._lw(lw)
        rgb = _rgb(color)
        for a, b in zip(edges[0::2], edges[1::2]):
            run = pts[a:b]
            if ls in _DASHES:
                on, off = (d * w for d in _DASHES[ls])
                parts = _dash(run, on, off)
            else:
                parts = [run]
            for p in parts:
                if len(p) == 1:
                    p = np.vstack([p, p])
                draw.line(p.ravel().tolist(), fill=rgb, width=w)

    def _draw_data(self, img):
        from PIL import ImageDraw
        s = self.fig.ss
        l, t, r, b = (v * s for v in self.box)
        crop = img.crop((l, t, r + 1, b + 1))
        draw = ImageDraw.Draw(crop, "RGBA")
        x0, x1 = self.xlim
        for it in self.items:
            k = it[0]
            if k == "band":
                _k, x, lo, hi, color, alpha = it
                ok = np.isfinite(x) & np.isfinite(lo) & np.isfinite(hi)
                if ok.sum() < 2:
                    continue
                X, Ylo = self._px(x[ok], lo[ok])
                _X, Yhi = self._px(x[ok], hi[ok])
                poly = np.concatenate([np.column_stack([X, Yhi]), np.column_stack([X, Ylo])[::-1]])
                poly -= (l, t)
                draw.polygon(poly.ravel().tolist(), fill=_rgb(color) + (round(alpha * 255),))
            elif k == "bars":
                _k, xa, xb, h, cols = it
                Xa, Y0 = self._px(xa, np.zeros(len(h)))
                Xb, Yh = self._px(xb, h)
                for i in range(len(h)):
                    if h[i] == 0:
                        continue
                    draw.rectangle((Xa[i] - l, min(Yh[i], Y0[i]) - t, Xb[i] - l, max(Yh[i], Y0[i]) - t),
                                   fill=_rgb(cols[i]))
        for it in self.items:  # lines above bands and bars
            k = it[0]
            if k == "line":
                _k, x, y, color, lw, ls = it
                X, Y = self._px(x, y)
                self._polyline(draw, X, Y, color, lw, ls, l, t)
            elif k == "hline":
                _k, y, color, lw, ls = it
                X, Y = self._px(np.array([x0, x1]), np.array([y, y]))
                self._polyline(draw, X, Y, color, lw, ls, l, t)
            elif k == "vline":
                _k, x, color, lw, ls = it
                X, Y = self._px(np.array([x, x]), np.array(self.ylim))
                self._polyline(draw, X, Y, color, lw, ls, l, t)
        img.paste(crop, (l, t))

    def _ticks(self, axis: int):
        """matplotlib's "auto" tick count: the axis length (pt) over 3 (x) or 2 (y) tick
        label sizes (10 pt), between 1 and 9 intervals (Axis.get_tick_space, MaxNLocator)."""
        lo, hi = self.xlim if axis == 0 else self.ylim
        l, t, r, b = self.box
        length_pt = (r - l if axis == 0 else b - t) / (self.fig.px_per_pt / self.fig.ss)
        n = int(np.clip(math.floor(length_pt / (10.0 * (3 if axis == 0 else 2))), 1, 9))
        ticks = nice_ticks(lo, hi, n)
        eps = 1e-10 * abs(hi - lo)
        return ticks[(ticks >= lo - eps) & (ticks <= hi + eps)]

    def _draw_frame(self, img, draw):
        fig = self.fig
        s = fig.ss
        l, t, r, b = (v * s for v in self.box)
        lw = max(1, round(0.8 * fig.px_per_pt))
        tick_len = round(3.5 * fig.px_per_pt)
        pad = round(3.5 * fig.px_per_pt)
        font = _font(round(10 * fig.px_per_pt))
        black = (0, 0, 0)
        if not self.right:
            draw.rectangle((l, t, r, b), outline=black, width=lw)
            # x ticks
            if self.xcategories is not None:
                xt = np.arange(len(self.xcategories), dtype=float)
                labels = self.xcategories
            else:
                xt = self._ticks(0)
                labels = tick_labels(xt)
            X, _ = self._px(xt, np.zeros(len(xt)))
            for xv, lab in zip(X, labels):
                draw.line((xv, b, xv, b + tick_len), fill=black, width=lw)
                if self.xtick_labels:
                    draw.text((xv, b + tick_len + pad), lab, font=font, fill=black, anchor="ma")
        # y ticks
        yt = self._ticks(1)
        _, Y = self._px(np.zeros(len(yt)), yt)
        for yv, lab in zip(Y, tick_labels(yt)):
            if self.right:
                draw.line((r, yv, r + tick_len, yv), fill=black, width=lw)
                draw.text((r + tick_len + pad, yv), lab, font=font, fill=black, anchor="lm")
            else:
                draw.line((l - tick_len, yv, l, yv), fill=black, width=lw)
                draw.text((l - tick_len - pad, yv), lab, font=font, fill=black, anchor="rm")
        return font, tick_len, pad

    def _tick_label_width(self, font, which):
        yt = self._ticks(1)
        return max((font.getlength(s) for s in tick_labels(yt)), default=0.0)

    def _draw_labels(self, img, draw, font, tick_len, pad):
        fig = self.fig
        s = fig.ss
        l, t, r, b = (v * s for v in self.box)
        if self.title:
            draw.text(((l + r) / 2, t - round(6 * fig.px_per_pt)), self.title,
                      font=_font(round(12 * fig.px_per_pt)), fill=(0, 0, 0), anchor="md")
        if self.xlabel:
            y = b + tick_len + pad + font.size * 1.15 + pad
            draw.text(((l + r) / 2, y), self.xlabel, font=font, fill=(0, 0, 0), anchor="ma")
        if self.ylabel:
            wlab = self._tick_label_width(font, "y")
            x = (r + tick_len + pad + wlab + pad) if self.right else (l - tick_len - pad - wlab - pad)
            fig.vtext(x, (t + b) / 2, self.ylabel, font, _rgb(self.ylabel_color),
                      "left" if self.right else "right")

    def _draw_legend(self, img, draw):
        if self.legend_loc is None or not self.legend_items:
            return
        fig = self.fig
        s = fig.ss
        l, t, r, b = (v * s for v in self.box)
        font = _font(round(self.legend_size * fig.px_per_pt))
        fs = font.size
        pad = 0.4 * fs
        handle = 2.0 * fs
        rows = [font.getlength(it[-1]) for it in self.legend_items]
        w = pad + handle + 0.8 * fs + max(rows) + pad
        h = pad + len(rows) * fs * 1.25 + pad
        loc = self.legend_loc
        if loc == "best":  # matplotlib's rule: the first corner that hides the fewest data points
            pts = [self._px(it[1], it[2]) for it in self.items if it[0] == "line"]

            def hidden(corner):
                cx, cy = _legend_origin(corner, l, t, r, b, w, h, fs)
                return sum(int(np.count_nonzero((X >= cx) & (X <= cx + w) & (Y >= cy) & (Y <= cy + h)))
                           for X, Y in pts)
            loc = min(_BEST_ORDER, key=hidden)
        x0, y0 = _legend_origin(loc, l, t, r, b, w, h, fs)
        draw.rounded_rectangle((x0, y0, x0 + w, y0 + h), radius=0.2 * fs, fill=(255, 255, 255, 204),
                               outline=(204, 204, 204), width=max(1, round(0.8 * fig.px_per_pt)))
        for i, it in enumerate(self.legend_items):
            yc = y0 + pad + (i + 0.5) * fs * 1.25
            hx = x0 + pad
            if it[0] == "line":
                _k, color, lw, ls, label = it
                self._polyline(draw, np.array([hx, hx + handle]), np.array([yc, yc]), color, lw, ls, 0, 0)
            else:
                _k, color, alpha, label = it
                draw.rectangle((hx, yc - 0.35 * fs, hx + handle, yc + 0.35 * fs),
                               fill=_rgb(color) + (round(alpha * 255),))
            draw.text((hx + handle + 0.8 * fs, yc), label, font=font, fill=(0, 0, 0), anchor="lm")


class Figure:
    """``width_in`` x ``height_in`` at ``dpi`` (the PNG's size), drawn at SUPERSAMPLE x."""

    def __init__(self, width_in: float, height_in: float, dpi: int = 90):
        self.size = (round(width_in * dpi), round(height_in * dpi))
        self.ss = SUPERSAMPLE
        self.px_per_pt = dpi / 72.0 * self.ss
        self.axes: list[Axes] = []
        self._vtexts: list = []

    def add_axes(self, rect, sharex: Axes | None = None) -> Axes:
        ax = Axes(self, rect, sharex)
        self.axes.append(ax)
        return ax

    def grid(self, nrows: int, ncols: int, left, right, bottom, top, hspace=0.2, wspace=0.2,
             sharex: bool = False) -> list[Axes]:
        """matplotlib's subplots_adjust geometry: ``hspace``/``wspace`` as fractions of the
        mean axes height/width."""
        h = (top - bottom) / (nrows + hspace * (nrows - 1))
        w = (right - left) / (ncols + wspace * (ncols - 1))
        out = []
        for i in range(nrows):
            for j in range(ncols):
                t = top - i * h * (1 + hspace)
                lft = left + j * w * (1 + wspace)
                out.append(self.add_axes((lft, t - h, lft + w, t), sharex=out[0] if sharex and out else None))
        if sharex:
            for ax in out[:-ncols]:
                ax.xtick_labels = False
        return out

    def vtext(self, x, y, text, font, color, side):
        self._vtexts.append((x, y, text, font, color, side))

    def render(self):
        from PIL import Image, ImageDraw
        W, H = self.size
        img = Image.new("RGB", (W * self.ss, H * self.ss), (255, 255, 255))
        panels = []
        for ax in self.axes:
            ax._limits()
            panels.append(ax)
            for tw in ax.twins:
                tw.xlim = ax.xlim
                tw._limits()
                panels.append(tw)
        for ax in panels:
            ax._draw_data(img)
        draw = ImageDraw.Draw(img, "RGBA")
        for ax in panels:
            font, tl, pad = ax._draw_frame(img, draw)
            ax._draw_labels(img, draw, font, tl, pad)
        for ax in panels:
            ax._draw_legend(img, draw)
        for x, y, text, font, color, side in self._vtexts:  # rotated labels (y axes)
            w = round(font.getlength(text)) + 2
            hgt = round(font.size * 1.3)
            tile = Image.new("L", (w, hgt), 0)
            ImageDraw.Draw(tile).text((1, hgt / 2), text, font=font, fill=255, anchor="lm")
            tile = tile.rotate(90, expand=True)
            px = round(x) if side == "left" else round(x) - tile.size[0]
            img.paste(Image.new("RGB", tile.size, color), (px, round(y - tile.size[1] / 2)), tile)
        return img.reduce(self.ss)

    def save(self, png: Path) -> None:
        """Atomically (``io.atomic.atomic_file``: a ``*.partial.png``, the name evaluate
        clears after an interruption, renamed when synced);
        zlib level 1: a third of level 6's encoding time for files ~10 % larger
        (docs/performance.md, "Fifth pass")."""
        from ..io.atomic import atomic_file
        img = self.render()
        png = Path(png)
        png.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(png, "wb", partial_name=png.stem + ".partial.png") as fh:
            img.save(fh, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
