"""Figures: one run at a glance, and the paper's figure layouts."""

from __future__ import annotations

# No backend is forced: headless machines fall back to Agg by themselves, and
# a notebook keeps its inline backend.
import matplotlib.pyplot as plt
import numpy as np

__all__ = ["plot_run", "signal", "finish_figure", "moving_average", "clip_view"]


def signal(resp, name: str) -> np.ndarray:
    """One named output of a ``TimeResponseData``."""
    return resp.outputs[resp.output_labels.index(name)]


def finish_figure(fig, axes, title):
    """Grid on every axis, a title, a tight layout; returns ``fig``."""
    for a in axes:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def moving_average(t, y, window: float) -> np.ndarray:
    """Centred moving average of ``y`` over ``window`` seconds.

    Parameters
    ----------
    t : array_like
        Sample times [s], increasing and evenly spaced.
    y : array_like
        Samples, the same length as ``t``.
    window : float
        Width of the averaging window [s]; at least one sample.

    Returns
    -------
    numpy.ndarray
        The averaged samples, the same length as ``y`` (the window shrinks at the ends).
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    dt = (t[-1] - t[0]) / max(len(t) - 1, 1)
    n = max(1, int(round(window / dt))) if dt > 0 else 1
    csum = np.concatenate([[0.0], np.cumsum(y)])
    lo = np.clip(np.arange(len(y)) - n // 2, 0, len(y))
    hi = np.clip(np.arange(len(y)) + n - n // 2, 0, len(y))
    return (csum[hi] - csum[lo]) / (hi - lo)


def clip_view(ax, values, margin: float = 0.15):
    """Set the y range of ``ax`` to the range of ``values`` (arrays), widened by ``margin``.

    Curves beyond it (an observer's peaking) leave the view; the caller says so.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    values : list of array_like
        The samples that must stay in view.
    margin : float
        Fraction of the range added above and below.

    Returns
    -------
    tuple of float
        The limits set.
    """
    lo = min(float(np.min(v)) for v in values)
    hi = max(float(np.max(v)) for v in values)
    pad = margin * (hi - lo) or 1.0
    ax.set_ylim(lo - pad, hi + pad)
    return lo - pad, hi + pad


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def plot_run(resp, title: str | None = None):
    """Path in the plane, tracking errors and torques of one run."""
    t = resp.time
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    ax[0, 0].plot(signal(resp, "x_ref"), signal(resp, "y_ref"), "k--", label="reference")
    ax[0, 0].plot(signal(resp, "x"), signal(resp, "y"), label="robot")
    ax[0, 0].set(xlabel="x [m]", ylabel="y [m]", aspect="equal", title="path")
    ax[0, 0].legend()
    for name, ref, lab in (("x", "x_ref", "$x_e$ [m]"), ("y", "y_ref", "$y_e$ [m]")):
        ax[0, 1].plot(t, signal(resp, name) - signal(resp, ref), label=lab)
    ax[0, 1].plot(t, _wrap(signal(resp, "theta") - signal(resp, "theta_ref")),
                  label=r"$\theta_e$ [rad]")
    ax[0, 1].set(xlabel="t [s]", title="tracking errors")
    ax[0, 1].legend()
    ax[1, 0].plot(t, signal(resp, "tau_r"), label=r"$\tau_r$")
    ax[1, 0].plot(t, signal(resp, "tau_l"), label=r"$\tau_l$")
    ax[1, 0].set(xlabel="t [s]", ylabel="N m", title="wheel torques")
    ax[1, 0].legend()
    v, w = signal(resp, "v"), signal(resp, "omega")
    ax[1, 1].plot(t, v, label="v [m/s]")
    ax[1, 1].plot(t, w, label=r"$\omega$ [rad/s]")
    vel_title = "velocities"
    if "v_hat" in resp.output_labels and resp.params.get("estimator") != "state":
        v_hat, w_hat = signal(resp, "v_hat"), signal(resp, "omega_hat")
        ax[1, 1].plot(t, v_hat, "--", label=r"$\hat v$ [m/s]")
        ax[1, 1].plot(t, w_hat, "--", label=r"$\hat\omega$ [rad/s]")
        # An observer's peaking (hundreds of m/s for milliseconds) would squash the
        # panel: the view keeps the true velocities and says what it leaves out.
        lo, hi = clip_view(ax[1, 1], [v, w])
        out = (v_hat < lo) | (v_hat > hi) | (w_hat < lo) | (w_hat > hi)
        if out.any():
            vel_title = (f"velocities (estimates off scale until t = {t[out].max():.2g} s:\n"
                         f"observer peaking, |v̂| up to {np.abs(v_hat).max():.3g} m/s)")
    ax[1, 1].set(xlabel="t [s]", title=vel_title)
    ax[1, 1].legend()
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle(title or resp.title)
    fig.tight_layout()
    return fig
