"""Figures: one run at a glance, and the paper's figure layouts."""

from __future__ import annotations

# No backend is forced: headless machines fall back to Agg by themselves, and
# a notebook keeps its inline backend.
import matplotlib.pyplot as plt
import numpy as np

__all__ = ["plot_run", "signal", "finish_figure"]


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
    ax[1, 1].plot(t, signal(resp, "v"), label="v [m/s]")
    ax[1, 1].plot(t, signal(resp, "omega"), label=r"$\omega$ [rad/s]")
    if "v_hat" in resp.output_labels and resp.params.get("estimator") != "state":
        ax[1, 1].plot(t, signal(resp, "v_hat"), "--", label=r"$\hat v$")
        ax[1, 1].plot(t, signal(resp, "omega_hat"), "--", label=r"$\hat\omega$")
    ax[1, 1].set(xlabel="t [s]", title="velocities")
    ax[1, 1].legend()
    for a in ax.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle(title or resp.title)
    fig.tight_layout()
    return fig
