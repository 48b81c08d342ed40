"""Plots of a trajectory: where people would rather look than read."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._model import Model  # noqa: E402
from ._output import atomic_path  # noqa: E402
from ._step import Trajectory  # noqa: E402


def plot_trajectory(model: Model, traj: Trajectory, path=None, title: str | None = None, *, force: bool = False):
    """Body COM paths, heights, energy, constraint error, and for contact models the
    contact forces, modes and touch-downs over time.

    **Arguments:**
    - `model`, `traj`: what was simulated and its record.
    - `path`: if given, the figure is saved there (PNG, written atomically) and closed.
    - `title`: figure title (default: the model's name).
    - `force`: overwrite an existing `path` (otherwise `OutputExistsError`).

    **Returns:** the matplotlib `Figure` (None once saved to `path`).
    """
    t = np.asarray(traj.t)
    pos = np.asarray(traj.pos)
    contact = model.n_contacts > 0
    fig, axes = plt.subplots(3 if contact else 2, 2, figsize=(11, 10.5 if contact else 7.5), constrained_layout=True)
    ax = axes
    for i, name in enumerate(model.body_names):
        ax[0, 0].plot(pos[:, i, 0], pos[:, i, 2], lw=1, label=name)
        ax[0, 1].plot(t, pos[:, i, 2], lw=1, label=name)
    ax[0, 0].set(xlabel="x (m)", ylabel="z (m)", title="centre-of-mass paths (side view)")
    ax[0, 0].set_aspect("equal", adjustable="datalim")
    ax[0, 1].set(xlabel="t (s)", ylabel="z (m)", title="heights")
    if model.n_bodies <= 10:
        ax[0, 1].legend(fontsize=7, loc="best")
    e = np.asarray(traj.energy)
    ax[1, 0].plot(t, e - e[0], lw=1)
    ax[1, 0].set(xlabel="t (s)", ylabel="E - E(0) (J)", title="energy change")
    ce = np.asarray(traj.constraint_error)
    ax[1, 1].semilogy(t, np.maximum(ce, 1e-16), lw=1, label="joint constraint error")
    ax[1, 1].semilogy(t, np.maximum(np.asarray(traj.residual), 1e-16), lw=1, label="solver residual")
    ax[1, 1].set(xlabel="t (s)", title="constraint error and residual")
    ax[1, 1].legend(fontsize=8)
    if contact:
        f = np.linalg.norm(np.asarray(traj.contact_force), axis=-1)
        a, _ = model.contact_bodies
        for k in range(model.n_contacts):
            if f[:, k].max() > 0:
                ax[2, 0].plot(t, f[:, k], lw=1, label=f"slot {k} ({model.body_names[a[k]]})")
        ax[2, 0].set(xlabel="t (s)", ylabel="|f| (N)", title="contact forces (impacts are impulses, not shown)")
        if 0 < len(ax[2, 0].lines) <= 12:
            ax[2, 0].legend(fontsize=7)
        modes = np.asarray(traj.contact_mode)
        ax[2, 1].imshow(modes.T, aspect="auto", interpolation="nearest", cmap="viridis", vmin=0, vmax=2,
                        extent=(t[0], t[-1], model.n_contacts - 0.5, -0.5))
        ax[2, 1].set(xlabel="t (s)", ylabel="contact slot", title="contact modes (dark off, green stick, yellow slide)")
        td = np.asarray(traj.touchdown)
        steps, slots = np.nonzero(td)
        ax[2, 1].plot(np.asarray(traj.touchdown_time)[steps, slots], slots, "rv", ms=5, label="touch-down")
        if len(steps):
            ax[2, 1].legend(fontsize=7, loc="upper right")
    fig.suptitle(title or model.name)
    if path is not None:
        try:
            with atomic_path(path, force) as tmp:
                fig.savefig(tmp, dpi=110, format="png")
        finally:
            plt.close(fig)
        return None
    return fig
