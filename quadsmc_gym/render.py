"""``rgb_array`` rendering with matplotlib (Agg): 3-D path vs reference, and tracking errors."""

from __future__ import annotations

import numpy as np

from ._layout import AXES


def render_rgb(history: np.ndarray, title: str = "") -> np.ndarray:
    """Render ``history`` rows ``[t, x, y, z, x_d, y_d, z_d, E(6)]`` to an ``(H, W, 3)`` uint8."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax = fig.add_subplot(1, 2, 2)
    h = np.atleast_2d(history)
    t = h[:, 0]
    ax3.plot(h[:, 1], h[:, 2], h[:, 3], label="quadrotor")
    ax3.plot(h[:, 4], h[:, 5], h[:, 6], "k--", label="reference")
    ax3.scatter(h[-1:, 1], h[-1:, 2], h[-1:, 3], color="C3")
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.legend(loc="upper left", fontsize=7)
    for i, name in enumerate(AXES):
        ax.plot(t, h[:, 7 + i], label=f"E_{name}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img
