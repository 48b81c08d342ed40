"""Pictures of a tuning run and of a gait's stability (matplotlib, Agg)."""

from __future__ import annotations

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_history(history, path, *, force: bool = False, metrics=None):
    """The loss (log scale) and each term's metric per iteration, stage boundaries marked,
    written to `path` (PNG, atomically)."""
    from newtonjax._output import atomic_path

    plt = _pyplot()
    it = np.array([e["iteration"] for e in history])
    loss = np.array([np.nan if e["loss"] is None else e["loss"] for e in history], float)
    names = list(metrics) if metrics is not None else sorted({k for e in history for k in e.get("metrics", {})})
    n = 1 + len(names)
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.9 * n + 0.6), sharex=True, squeeze=False)
    ax = axes[0, 0]
    ax.semilogy(it, np.where(loss > 0, loss, np.nan), "k.-")
    ax.set_ylabel("loss")
    ax.set_title("tuning history")
    rejected = [e["iteration"] for e in history if not e.get("accepted", True)]
    for r in rejected:
        ax.axvline(r, color="r", alpha=0.15)
    stages = [e["iteration"] for i, e in enumerate(history) if i and e["stage"] != history[i - 1]["stage"]]
    for k, name in enumerate(names):
        a = axes[k + 1, 0]
        v = np.array([e.get("metrics", {}).get(name, np.nan) for e in history], float)
        a.plot(it, v, ".-")
        a.set_ylabel(name)
    for a in axes[:, 0]:
        for s in stages:
            a.axvline(s - 0.5, color="b", ls="--", alpha=0.5)
    axes[-1, 0].set_xlabel("iteration (red: rejected steps; blue dashes: a longer horizon)")
    fig.tight_layout()
    with atomic_path(path, force) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    return path


def plot_multipliers(mu, path, *, force: bool = False, title: str = "Floquet multipliers", fd=None):
    """The multipliers `mu` (complex) against the unit circle (and the finite-difference
    ones `fd`, when given), written to `path` (PNG, atomically)."""
    from newtonjax._output import atomic_path

    plt = _pyplot()
    mu = np.asarray(mu)
    fig, ax = plt.subplots(figsize=(5, 5))
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), "k-", lw=1, label="unit circle")
    ax.plot(mu.real, mu.imag, "bo", ms=5, label="autodiff")
    if fd is not None:
        fd = np.asarray(fd)
        ax.plot(fd.real, fd.imag, "rx", ms=7, label="finite differences")
    r = max(1.1, float(np.max(np.abs(mu))) * 1.1 if mu.size else 1.1)
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_aspect("equal")
    ax.axhline(0, color="0.8", lw=0.5)
    ax.axvline(0, color="0.8", lw=0.5)
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    rho = float(np.max(np.abs(mu))) if mu.size else float("nan")
    ax.set_title(f"{title}\nmax |mu| = {rho:.4f} ({'stable' if rho < 1 else 'NOT stable'})")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    with atomic_path(path, force) as tmp:
        fig.savefig(tmp, format="png", dpi=90)
    plt.close(fig)
    return path


__all__ = ["plot_history", "plot_multipliers"]
