"""Rendering of a ``QuadSMC`` episode: ``rgb_array`` frames and a ``human`` window.

A frame has four panels: the top view ``x``-``y`` [m] (the reference as a star when the
position reference is a fixed point, else its path dashed, with the current reference point
as a ring), the altitude ``z`` [m] against ``z_d`` and the position [m] and attitude [rad]
tracking errors against time [s] (symmetric-log axes: the transient and the millimetre-level
residual both read), with the episode time in the corner.

Drawing is split by cost.  Axes, ticks, labels and everything known before the episode (the
reference) are drawn once per episode by matplotlib (Agg) into a background image; each step
only adds its new line segments to a persistent canvas with PIL, and a frame is that canvas
plus the current markers.  A frame therefore costs well under a millisecond instead of a full
matplotlib redraw; the background is redrawn (and the traces replayed) only when a trace
leaves its axis limits, which then grow geometrically.

``human`` mode shows the same frames in a matplotlib window (no pygame), refreshed at most
:data:`HUMAN_MAX_FPS` times per simulated second, with the episode paced to play in real
time.  The window needs a display and an interactive matplotlib backend (:func:`check_human`
names what is missing).  Without them -- a headless server, CI -- the env still runs in
``human`` mode, paced, and logs once (logger ``quadsmc_gym``) that nothing can be shown and
what to use instead, so Gymnasium's ``check_env`` and ``rl_zoo3.enjoy`` without
``--no-render`` run everywhere.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from ._layout import AXES

__all__ = ["EpisodeRenderer", "HumanWindow", "render_rgb", "renderer_for", "check_human", "render_fps",
           "HUMAN_MAX_FPS", "FRAME_SIZE"]

#: ``(width, height)`` of an ``rgb_array`` frame in pixels (both even, as video codecs want).
FRAME_SIZE = (800, 480)
#: Window refreshes per simulated second in ``human`` mode (the episode still plays in real
#: time: intermediate steps are simulated without redrawing).
HUMAN_MAX_FPS = 25.0
_DPI = 100
_LINTHRESH = 1e-2  # symlog: linear within +-1 cm / +-0.01 rad
_CAP = 1e3  # axis limits never grow past this: a diverging run is clipped at the border
_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44)]  # matplotlib C0, C1, C2
_QUAD = (214, 39, 40)  # C3
_REF = (40, 40, 40)
_LOG = logging.getLogger("quadsmc_gym")
_NON_INTERACTIVE = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}


_WARNED_HEADLESS = False


def render_fps(control_dt: float) -> float | int:
    """Frames per second at which one frame per control step plays in real time:
    ``1 / control_dt`` (an ``int`` when it is one, e.g. 100 at the default 10 ms)."""
    fps = 1.0 / float(control_dt)
    return int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps


def check_human() -> None:
    """Raise :class:`gymnasium.error.DependencyNotInstalled` unless a matplotlib window can open.

    Needs matplotlib, a display (``DISPLAY`` or ``WAYLAND_DISPLAY`` on Linux) and an interactive
    backend (not ``Agg`` & co.; ``MPLBACKEND`` selects one).
    """
    from gymnasium.error import DependencyNotInstalled

    hint = ("; use render_mode='rgb_array' (e.g. with gymnasium.wrappers.RecordVideo), or "
            "--no-render with rl_zoo3.enjoy")
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - matplotlib is a dependency
        raise DependencyNotInstalled("render_mode='human' needs matplotlib" + hint) from exc
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        raise DependencyNotInstalled(
            "render_mode='human' opens a matplotlib window, but there is no display "
            "(DISPLAY and WAYLAND_DISPLAY are unset)" + hint)
    backend = str(matplotlib.get_backend()).lower()
    if backend in _NON_INTERACTIVE:
        raise DependencyNotInstalled(
            f"render_mode='human' opens a matplotlib window, but the matplotlib backend "
            f"{backend!r} is non-interactive (set MPLBACKEND, e.g. to TkAgg or QtAgg)" + hint)


def _nice_up(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k that is >= ``x``."""
    x = max(float(x), 1e-12)
    k = np.floor(np.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10**k >= x * (1 - 1e-12):
            return float(m * 10**k)
    return float(10 ** (k + 1))  # pragma: no cover


def _font(size: int):
    from matplotlib import font_manager
    from PIL import ImageFont

    try:
        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except OSError:  # pragma: no cover
        return ImageFont.load_default(size=size)


class EpisodeRenderer:
    """Incremental frames of one episode from history rows ``[t, x, y, z, x_d, y_d, z_d, E(6)]``.

    Parameters
    ----------
    ref_t, ref_xyz : array_like
        Reference samples over the episode, ``(n,)`` times [s] and ``(n, 3)`` positions [m]
        (drawn in the background; a fixed point when the positions do not move).
    t_end : float
        End of the time axes [s] (the episode duration).
    title : str
        Drawn above the panels.
    size : (int, int)
        Frame ``(width, height)`` in pixels.
    """

    def __init__(self, ref_t, ref_xyz, t_end: float, title: str = "",
                 size: Sequence[int] = FRAME_SIZE) -> None:
        self.ref_t = np.asarray(ref_t, dtype=float).ravel()
        self.ref_xyz = np.asarray(ref_xyz, dtype=float).reshape(-1, 3)
        if self.ref_t.size != self.ref_xyz.shape[0] or self.ref_t.size == 0:
            raise ValueError("ref_t and ref_xyz must hold the same number (>= 1) of samples")
        self.t_end = float(t_end)
        if not self.t_end > 0:
            raise ValueError(f"t_end must be > 0, got {t_end!r}")
        self.title = title
        self.size = (int(size[0]), int(size[1]))
        fixed = np.ptp(self.ref_xyz, axis=0) if self.ref_xyz.shape[0] > 1 else np.zeros(3)
        self.fixed_point = bool(np.all(fixed[:2] < 1e-9))
        self._store = np.empty((256, 13))
        self._n = 0
        self._drawn = 0
        self._limits: dict[str, tuple[float, ...]] | None = None
        self._font = _font(14)
        self.n_backgrounds = 0  # backgrounds drawn (for tests and diagnostics)

    # ---- data ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode (the limits restart from the reference)."""
        self._n = 0
        self._drawn = 0
        self._limits = None

    def append(self, rows) -> None:
        """Add history rows (``(13,)`` or ``(k, 13)``)."""
        r = np.asarray(rows, dtype=float)
        if r.size == 0:
            return
        r = np.atleast_2d(r)
        if r.shape[1] != 13:
            raise ValueError(f"history rows must have 13 columns, got shape {r.shape}")
        if self._n + len(r) > len(self._store):
            grown = np.empty((max(2 * len(self._store), self._n + len(r)), 13))
            grown[: self._n] = self._store[: self._n]
            self._store = grown
        self._store[self._n : self._n + len(r)] = r
        self._n += len(r)

    @property
    def _rows(self) -> np.ndarray:
        return self._store[: self._n]

    # ---- limits -----------------------------------------------------------------------------
    def _initial_limits(self, first: np.ndarray | None) -> dict[str, tuple[float, ...]]:
        pts = self.ref_xyz if first is None else np.vstack([self.ref_xyz, first[1:4]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        c = (lo + hi) / 2
        half = max(float(np.max(hi[:2] - lo[:2])) / 2 * 1.3, 0.2)
        zhalf = max(float(hi[2] - lo[2]) / 2 * 1.3, 0.2)
        e = np.zeros(6) if first is None else np.abs(np.nan_to_num(first[7:13]))
        return {"xy": (float(c[0]), float(c[1]), half),
                "z": (float(c[2]), zhalf),
                "epos": (_nice_up(max(1.2 * e[:3].max(), 0.1)),),
                "eatt": (_nice_up(max(1.2 * e[3:].max(), 0.1)),)}

    def _grow(self, rows: np.ndarray) -> bool:
        """Widen the limits to hold ``rows``; True if they changed."""
        lim = dict(self._limits)
        fin = np.where(np.isfinite(rows), rows, 0.0)
        cx, cy, half = lim["xy"]
        dev = max(np.abs(fin[:, 1] - cx).max(), np.abs(fin[:, 2] - cy).max())
        if dev > half:
            lim["xy"] = (cx, cy, min(_nice_up(1.5 * dev), _CAP))
        cz, zhalf = lim["z"]
        dz = np.abs(fin[:, 3] - cz).max()
        if dz > zhalf:
            lim["z"] = (cz, min(_nice_up(1.5 * dz), _CAP))
        for key, cols in (("epos", slice(7, 10)), ("eatt", slice(10, 13))):
            m = np.abs(fin[:, cols]).max()
            if m > lim[key][0]:
                lim[key] = (min(_nice_up(2.0 * m), _CAP),)
        changed = lim != self._limits
        self._limits = lim
        return changed

    # ---- background ---------------------------------------------------------------------------
    def _background(self) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from PIL import Image

        w, h = self.size
        fig = Figure(figsize=(w / _DPI, h / _DPI), dpi=_DPI)
        FigureCanvasAgg(fig)
        gs = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.55), left=0.085, right=0.985,
                              bottom=0.105, top=0.9, wspace=0.3, hspace=0.42)
        ax_xy, ax_z = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[1, 0])
        ax_ep, ax_ea = fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 1])
        lim = self._limits
        cx, cy, half = lim["xy"]
        ax_xy.set_xlim(cx - half, cx + half)
        ax_xy.set_ylim(cy - half, cy + half)
        ax_xy.set_aspect("equal", adjustable="box")
        ax_xy.set_xlabel("x [m]  (top view)", labelpad=1)
        ax_xy.set_ylabel("y [m]", labelpad=1)
        if self.fixed_point:
            ax_xy.plot(*self.ref_xyz[0, :2], marker="*", ms=13, color="k", ls="none",
                       label="reference (fixed)")
        else:
            ax_xy.plot(self.ref_xyz[:, 0], self.ref_xyz[:, 1], "k--", lw=1, label="reference")
        ax_xy.plot([], [], color=np.array(_QUAD) / 255, lw=2, label="quadrotor")
        ax_xy.legend(fontsize=8, loc="lower left", bbox_to_anchor=(-0.02, 1.0), ncol=2,
                     frameon=False, handlelength=1.5, borderaxespad=0.1, columnspacing=1.0)
        cz, zhalf = lim["z"]
        ax_z.set_xlim(0, self.t_end)
        ax_z.set_ylim(cz - zhalf, cz + zhalf)
        ax_z.plot(self.ref_t, self.ref_xyz[:, 2], "k--", lw=1, label="z_d")
        ax_z.plot([], [], color=np.array(_QUAD) / 255, lw=2, label="z")
        ax_z.legend(fontsize=7, loc="upper right", ncol=2, framealpha=0.8)
        ax_z.set_xlabel("t [s]", labelpad=1)
        ax_z.set_ylabel("z [m]", labelpad=1)
        for ax, key, names, unit in ((ax_ep, "epos", AXES[:3], "m"),
                                     (ax_ea, "eatt", AXES[3:], "rad")):
            top = lim[key][0]
            ax.set_xlim(0, self.t_end)
            ax.set_yscale("symlog", linthresh=_LINTHRESH, linscale=0.6)
            ax.set_ylim(-top, top)
            ax.axhline(0.0, color="0.6", lw=0.6)
            for i, n in enumerate(names):
                ax.plot([], [], color=np.array(_COLORS[i]) / 255, lw=2, label=f"E_{n}")
            ax.legend(fontsize=7, loc="upper right", ncol=3, framealpha=0.8)
            ax.set_ylabel(f"error [{unit}]", labelpad=1)
            ax.set_title(f"{'position' if unit == 'm' else 'attitude'} tracking error "
                         f"(symlog, linear within {_LINTHRESH:g} {unit})", fontsize=10, pad=3)
        ax_ea.set_xlabel("t [s]", labelpad=1)
        for ax in (ax_xy, ax_z, ax_ep, ax_ea):
            ax.tick_params(labelsize=8)
            ax.grid(True, alpha=0.3)
        fig.suptitle(self.title, fontsize=12, x=0.02, ha="left", y=0.985)
        fig.canvas.draw()
        self._img = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        self._buf = np.array(self._img)  # the canvas as numpy, kept in sync where drawn
        self._maps = {k: _PanelMap(ax, h) for k, ax in
                      (("xy", ax_xy), ("z", ax_z), ("epos", ax_ep), ("eatt", ax_ea))}
        self._last: dict[str, np.ndarray] = {}
        self._drawn = 0
        self.n_backgrounds += 1

    def _series(self, rows: np.ndarray) -> list[tuple[str, str, np.ndarray, tuple]]:
        t = rows[:, 0]
        out = [("xy", "xy", rows[:, 1], rows[:, 2], _QUAD),
               ("z", "z", t, rows[:, 3], _QUAD)]
        for i in range(3):
            out.append(("epos", f"e{i}", t, rows[:, 7 + i], _COLORS[i]))
            out.append(("eatt", f"a{i}", t, rows[:, 10 + i], _COLORS[i]))
        return out

    def _draw_new(self) -> None:
        from PIL import ImageDraw

        new = self._rows[self._drawn:]
        if not len(new):
            return
        draw = ImageDraw.Draw(self._img)
        lo = np.array([np.inf, np.inf])
        hi = -lo
        for key, name, x, y, color in self._series(new):
            px = self._maps[key](x, y)
            prev = self._last.get(name)
            seq = px if prev is None else np.vstack([prev, px])
            if len(seq) >= 2:
                draw.line(seq.ravel().tolist(), fill=color, width=2)
                lo, hi = np.minimum(lo, seq.min(axis=0)), np.maximum(hi, seq.max(axis=0))
            self._last[name] = px[-1:]
        self._drawn = len(self._rows)
        if np.all(np.isfinite(lo)):  # copy the touched box of the PIL canvas into the buffer
            h, w = self._buf.shape[:2]
            x0, y0 = max(int(lo[0]) - 3, 0), max(int(lo[1]) - 3, 0)
            x1, y1 = min(int(hi[0]) + 4, w), min(int(hi[1]) + 4, h)
            self._buf[y0:y1, x0:x1] = np.asarray(self._img.crop((x0, y0, x1, y1)))

    # ---- frames -------------------------------------------------------------------------------
    def frame(self) -> np.ndarray:
        """The current ``(H, W, 3)`` uint8 frame (a new array)."""
        rows = self._rows
        if self._limits is None:
            self._limits = self._initial_limits(rows[0] if len(rows) else None)
            if len(rows):
                self._grow(rows)
            self._background()
        elif len(rows) > self._drawn and self._grow(rows[self._drawn:]):
            self._background()  # a trace left its axes: redraw with wider limits, replay all
        self._draw_new()
        img = self._buf.copy()
        if len(rows):
            last = rows[-1]
            m = self._maps["xy"]
            _stamp(img, m(last[1:2], last[2:3])[0], _DOT5, _QUAD)
            if not self.fixed_point:
                _stamp(img, m(last[4:5], last[5:6])[0], _RING6, _REF)
            _stamp(img, self._maps["z"](last[0:1], last[3:4])[0], _DOT4, _QUAD)
            self._text(img, f"t = {last[0]:.2f} s")
        return img

    def _text(self, img: np.ndarray, text: str) -> None:
        """Draw ``text`` right-aligned at the top right from cached glyphs."""
        glyphs = [self._glyph(c) for c in text]
        x = self.size[0] - 10 - sum(g.shape[1] for g in glyphs)
        for g in glyphs:
            hh, ww = g.shape
            region = img[8 : 8 + hh, x : x + ww]
            region[...] = (region * (1.0 - g[..., None])).astype(np.uint8)
            x += ww

    def _glyph(self, c: str) -> np.ndarray:
        cache = self.__dict__.setdefault("_glyphs", {})
        if c not in cache:
            from PIL import Image, ImageDraw

            w = max(int(round(self._font.getlength(c))), 1)
            im = Image.new("L", (w + 1, 18), 0)
            ImageDraw.Draw(im).text((0, 0), c, fill=255, font=self._font)
            cache[c] = np.asarray(im, dtype=float) / 255.0
        return cache[c]


class _PanelMap:
    """Data -> image pixels of one axes (exact matplotlib mapping, clipped into the axes)."""

    def __init__(self, ax, height: int) -> None:
        (x0, y0), (x1, y1) = ax.get_window_extent().get_points()
        self.box = (x0 + 1.0, height - y1 + 1.0, x1 - 1.0, height - y0 - 1.0)
        self._sx = ax.xaxis.get_transform().transform
        self._sy = ax.yaxis.get_transform().transform
        (dx0, dx1), (dy0, dy1) = ax.get_xlim(), ax.get_ylim()
        sx0, sx1 = self._sx(np.array([dx0, dx1]))
        sy0, sy1 = self._sy(np.array([dy0, dy1]))
        self._ax = ((x1 - x0) / (sx1 - sx0), x0 - sx0 * (x1 - x0) / (sx1 - sx0))
        ay = (y1 - y0) / (sy1 - sy0)
        self._ay = (-ay, height - (y0 - sy0 * ay))  # image rows grow downwards

    def __call__(self, x, y) -> np.ndarray:
        x = np.clip(np.nan_to_num(np.asarray(x, dtype=float), nan=0.0), -1e12, 1e12)
        y = np.clip(np.nan_to_num(np.asarray(y, dtype=float), nan=0.0), -1e12, 1e12)
        px = self._ax[0] * self._sx(x) + self._ax[1]
        py = self._ay[0] * self._sy(y) + self._ay[1]
        b = self.box
        return np.column_stack([np.clip(px, b[0], b[2]), np.clip(py, b[1], b[3])])


def _disc(r: float, ring: float = 0.0) -> np.ndarray:
    k = int(np.ceil(r)) + 1
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    d = np.hypot(xx, yy)
    inside = np.clip(r + 0.5 - d, 0.0, 1.0)
    if ring:
        inside = inside * np.clip(d - (r - ring) + 0.5, 0.0, 1.0)
    return inside


_DOT5, _DOT4, _RING6 = _disc(5.0), _disc(4.0), _disc(6.5, ring=2.0)


def _stamp(img: np.ndarray, center, mask: np.ndarray, color) -> None:
    """Alpha-blend ``color`` through ``mask`` centred at pixel ``center`` (clipped at borders)."""
    k = mask.shape[0] // 2
    cx, cy = int(round(center[0])), int(round(center[1]))
    h, w = img.shape[:2]
    x0, y0, x1, y1 = cx - k, cy - k, cx + k + 1, cy + k + 1
    mx0, my0 = max(0, -x0), max(0, -y0)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x1 <= x0 or y1 <= y0:
        return
    m = mask[my0 : my0 + (y1 - y0), mx0 : mx0 + (x1 - x0), None]
    region = img[y0:y1, x0:x1]
    region[...] = (region * (1.0 - m) + np.asarray(color, dtype=float) * m).astype(np.uint8)


class HumanWindow:
    """A matplotlib window showing frames, paced to real time.

    Parameters
    ----------
    title : str
        Window title.
    max_fps : float
        At most this many refreshes per second of simulated time.
    """

    def __init__(self, title: str = "QuadSMC", max_fps: float = HUMAN_MAX_FPS) -> None:
        from gymnasium.error import DependencyNotInstalled

        self.headless = False
        try:
            check_human()
        except DependencyNotInstalled as exc:
            self.headless = True
            global _WARNED_HEADLESS
            if not _WARNED_HEADLESS:
                _LOG.warning("%s; the episode runs paced to real time without a window", exc)
                _WARNED_HEADLESS = True
        self.title = title
        self.max_fps = float(max_fps)
        self._fig = None
        self._im = None
        self._wall0: float | None = None
        self._sim0 = 0.0
        self._last_sim = -np.inf
        self.n_shown = 0

    def due(self, sim_time: float) -> bool:
        """Whether the window should be refreshed at simulated time ``sim_time`` [s]."""
        return sim_time < self._last_sim or sim_time - self._last_sim >= 1.0 / self.max_fps - 1e-9

    def show(self, frame: np.ndarray, sim_time: float) -> None:
        """Display ``frame`` (``None``: nothing to show, headless) and wait until wall time has
        caught up with ``sim_time``."""
        if self._wall0 is None or sim_time < self._last_sim:  # first frame or a new episode
            self._wall0, self._sim0 = time.perf_counter(), sim_time
        self._last_sim = sim_time
        self.n_shown += 1
        wait = (sim_time - self._sim0) - (time.perf_counter() - self._wall0)
        if self.headless or frame is None:
            if wait > 0:
                time.sleep(wait)
            return
        import matplotlib.pyplot as plt

        if self._fig is None or not plt.fignum_exists(self._fig.number):
            self._fig = plt.figure(self.title, figsize=(frame.shape[1] / _DPI,
                                                        frame.shape[0] / _DPI), dpi=_DPI)
            ax = self._fig.add_axes((0, 0, 1, 1))
            ax.set_axis_off()
            self._im = ax.imshow(frame, interpolation="nearest")
            plt.show(block=False)
        else:
            self._im.set_data(frame)
        self._fig.canvas.draw_idle()
        plt.pause(max(wait, 1e-3))

    def close(self) -> None:
        if self._fig is not None:
            import matplotlib.pyplot as plt

            plt.close(self._fig)
            self._fig = None


def renderer_for(scenario) -> EpisodeRenderer:
    """The :class:`EpisodeRenderer` of a :class:`~quadsmc_gym.scenarios.Scenario` (its position
    reference sampled at the control rate over the episode, titled with its name)."""
    n = max(int(round(scenario.duration / scenario.control_dt)) + 1, 2)
    t = np.linspace(0.0, scenario.duration, n)
    return EpisodeRenderer(t, scenario.reference.evaluate(t)[0][:, :3], scenario.duration,
                           title=scenario.name)


def render_rgb(history: np.ndarray, title: str = "", scenario=None) -> np.ndarray:
    """One ``(H, W, 3)`` uint8 frame of ``history`` rows ``[t, x, y, z, x_d, y_d, z_d, E(6)]``.

    With ``scenario`` the frame equals the env's (reference and time axis from the scenario);
    without, the reference is taken from the rows themselves.
    """
    h = np.atleast_2d(np.asarray(history, dtype=float))
    if scenario is not None:
        r = renderer_for(scenario)
    else:
        r = EpisodeRenderer(h[:, 0], h[:, 4:7], max(float(h[-1, 0]), 1.0), title)
    r.append(h)
    return r.frame()
