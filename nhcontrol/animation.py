"""An animated GIF of the robot following its reference.

:func:`animate` draws, frame by frame, the robot as an oriented triangle with
its two wheels, the point ``(x, y)`` the model tracks (the axle mid-point),
a trail of where it has been, the reference path and the reference point
``(x_ref, y_ref)`` it is chasing (with the reference heading as a faint
ghost), and, under output feedback, the estimated position ``(x_hat,
y_hat)``. It reads a ``TimeResponseData`` from :func:`nhcontrol.simulate`
(or any response with outputs ``x, y, theta``) and writes the GIF with
matplotlib's ``FuncAnimation`` and ``PillowWriter``, atomically
(:func:`nhcontrol.io.atomic_path`): an interrupted run leaves no partial
file.

The figure is a bare :class:`matplotlib.figure.Figure` on the Agg canvas,
so animating changes no pyplot state (no stray figure in a notebook, no
backend switch).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .io import atomic_path

__all__ = ["animate", "robot_outline"]

#: Body outline in units of the body length: nose ahead, two rear corners.
_BODY = np.array([[1.0, 0.0], [-0.55, 0.6], [-0.55, -0.6]])
#: Wheels: segments along the heading at the two ends of the axle.
_WHEELS = np.array([[[-0.3, 0.75], [0.3, 0.75]], [[-0.3, -0.75], [0.3, -0.75]]])


def _require_pillow():
    try:
        import PIL  # noqa: F401
    except ImportError:  # pragma: no cover - matplotlib itself depends on pillow
        raise ImportError("nhcontrol.animation writes GIFs with pillow, which is not "
                          "installed: pip install 'nhcontrol[notebooks]' "
                          "(or pip install pillow)") from None


def robot_outline(x: float, y: float, theta: float, size: float):
    """Body triangle (3, 2) and wheel segments (2, 2, 2) of the robot at a pose."""
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]]) * size
    centre = np.array([x, y])
    return _BODY @ rot.T + centre, _WHEELS @ rot.T + centre


def _signals(resp, names):
    labels = list(getattr(resp, "output_labels", []))
    missing = [n for n in names if n not in labels]
    if missing:
        raise ValueError(f"the response has no output(s) {missing}; animate needs x, y, "
                         f"theta (it has {labels})")
    return [np.asarray(resp.outputs[labels.index(n)], dtype=float) for n in names]


def _optional(resp, names):
    labels = list(resp.output_labels)
    if all(n in labels for n in names):
        return [np.asarray(resp.outputs[labels.index(n)], dtype=float) for n in names]
    return None


def animate(resp, path, fps: int = 20, stride: int | None = None, *, max_frames: int = 120,
            trail: float | None = None, size: float | None = None, dpi: int = 80,
            estimate: bool | None = None, title: str | None = None) -> Path:
    """Write an animated GIF of a closed-loop run.

    Parameters
    ----------
    resp : control.TimeResponseData
        A run with outputs ``x, y, theta``; ``x_ref, y_ref`` (and
        ``theta_ref``) draw the reference, ``x_hat, y_hat`` the estimate.
    path : str or Path
        Where to write; must end in ``.gif``. Written atomically.
    fps : int
        Frames per second of the GIF.
    stride : int, optional
        Use every ``stride``-th sample as a frame (the last sample is always
        a frame). Default: the smallest stride giving at most
        ``max_frames`` frames.
    max_frames : int
        Frame budget when ``stride`` is not given.
    trail : float, optional
        Length of the trail in seconds (default: the whole past path).
    size : float, optional
        Body length in metres (default: 6 % of the larger side of the plot).
    dpi : int
        Resolution of the 5 x 5 inch frames.
    estimate : bool, optional
        Draw ``(x_hat, y_hat)`` (default: when the response has them and its
        ``params`` do not say ``estimator="state"``).
    title : str, optional
        Figure title (default: the response's title).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ValueError
        Missing ``x, y, theta``, non-finite samples, fewer than one sample,
        a path not ending in ``.gif``, or non-positive ``fps``, ``stride``,
        ``max_frames``, ``trail``, ``size`` or ``dpi``.
    ImportError
        If pillow is not installed.
    """
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"animate writes GIF files; the path must end in .gif, got {str(path)!r}")
    for name, value in (("fps", fps), ("max_frames", max_frames), ("dpi", dpi)):
        if not (isinstance(value, (int, np.integer)) and value > 0):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if stride is not None and not (isinstance(stride, (int, np.integer)) and stride > 0):
        raise ValueError(f"stride must be a positive integer, got {stride!r}")
    for name, value in (("trail", trail), ("size", size)):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite positive number, got {value!r}")

    t = np.asarray(resp.time, dtype=float)
    x, y, th = _signals(resp, ("x", "y", "theta"))
    if t.size < 1:
        raise ValueError("the response has no samples")
    ref = _optional(resp, ("x_ref", "y_ref"))
    ref_th = _optional(resp, ("theta_ref",))
    params = getattr(resp, "params", None) or {}
    if estimate is None:
        estimate = params.get("estimator", None) != "state"
    est = _optional(resp, ("x_hat", "y_hat")) if estimate else None
    drawn = [t, x, y, th] + (ref or []) + (ref_th or []) + (est or [])
    if not all(np.all(np.isfinite(a)) for a in drawn):
        raise ValueError("the response has non-finite samples (a diverged run?); "
                         "nothing to animate")

    _require_pillow()
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    n = t.size
    if stride is None:
        stride = max(1, math.ceil(n / max_frames))
    frames = list(range(0, n, stride))
    if frames[-1] != n - 1:
        frames.append(n - 1)

    # plot extent: robot and reference paths (estimates may peak far away; not included)
    xs = np.concatenate([x, ref[0]]) if ref else x
    ys = np.concatenate([y, ref[1]]) if ref else y
    span = max(np.ptp(xs), np.ptp(ys), 0.5)
    if size is None:
        size = 0.06 * span
    pad = 0.08 * span + 1.2 * size
    cx, cy = 0.5 * (xs.max() + xs.min()), 0.5 * (ys.max() + ys.min())
    half = 0.5 * span + pad

    class _Canvas(FigureCanvasAgg):
        def draw_idle(self, *args, **kwargs):
            """No-op: the writer draws each frame once when it grabs it
            (FuncAnimation would otherwise draw every frame twice)."""

    fig = Figure(figsize=(5, 5), dpi=dpi)
    _Canvas(fig)
    ax = fig.add_subplot()
    ax.set(xlim=(cx - half, cx + half), ylim=(cy - half, cy + half), aspect="equal",
           xlabel="x [m]", ylabel="y [m]")
    ax.grid(True, alpha=0.3)
    ax.set_title(title if title is not None else (getattr(resp, "title", None) or ""),
                 fontsize=10)
    if ref:
        if np.ptp(ref[0]) > 0 or np.ptp(ref[1]) > 0:
            ax.plot(ref[0], ref[1], "k--", lw=0.8, alpha=0.6, label="reference")
        ref_dot, = ax.plot([], [], "rx", ms=8, mew=2,
                           label="reference point" if np.ptp(ref[0]) or np.ptp(ref[1])
                           else "target")
    ghost = None
    if ref and ref_th:
        ghost = Polygon(_BODY, closed=True, fc="none", ec="tab:red", lw=0.8, alpha=0.5)
        ax.add_patch(ghost)
    trail_line, = ax.plot([], [], "-", color="tab:blue", lw=1.5, label="robot")
    body = Polygon(_BODY, closed=True, fc="tab:blue", ec="navy", alpha=0.8)
    ax.add_patch(body)
    wheels = [ax.plot([], [], "-", color="k", lw=3, solid_capstyle="butt")[0] for _ in range(2)]
    point, = ax.plot([], [], "o", color="navy", ms=4)
    if est:
        est_dot, = ax.plot([], [], "o", mfc="none", mec="tab:orange", ms=7, mew=1.5,
                           label="estimate")
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    # fixed margins, no layout engine: with one, every saved frame is drawn twice
    fig.subplots_adjust(left=0.15, right=0.96, bottom=0.11, top=0.93)

    def update(k):
        start = 0 if trail is None else int(np.searchsorted(t, t[k] - trail))
        trail_line.set_data(x[start:k + 1], y[start:k + 1])
        tri, wh = robot_outline(x[k], y[k], th[k], size)
        body.set_xy(tri)
        for line, seg in zip(wheels, wh):
            line.set_data(seg[:, 0], seg[:, 1])
        point.set_data([x[k]], [y[k]])
        if ref:
            ref_dot.set_data([ref[0][k]], [ref[1][k]])
            if ghost is not None:
                ghost.set_xy(robot_outline(ref[0][k], ref[1][k], ref_th[0][k], size)[0])
        if est:
            est_dot.set_data([est[0][k]], [est[1][k]])
        clock.set_text(f"t = {t[k]:.2f} s")

    anim = FuncAnimation(fig, update, frames=frames, blit=False, repeat=False)
    with atomic_path(path) as tmp:
        anim.save(tmp, writer=PillowWriter(fps=int(fps)), dpi=dpi)
    return path
