"""The README's pictures, drawn from outputs the commands write (nothing is simulated here).

    .venv/bin/python scripts/make_figures.py [--walk out/walk] [--climb out/climb] [--tune out/tune_arm]
                                             [--out docs/img]

- `walk_stride.png`: side views of the biped at six instants across one stride of a
  `newtonjax walk` run (its `trajectory.npz` and `metrics.json`), each body's silhouette
  (its shape projected on the x-z plane), the contact points that carry weight marked;
- `climb_stairs.png`: the biped on the staircase of a `newtonjax climb` run, its
  silhouette at evenly spaced instants from the first step onto the stairs to the end;
- `tune_loss.png`: the loss curve of a `newtonjax tune` run (its `history.json`);
- `tune_walk_loss.png`, `tune_walk_before_after.png`: a biped tuning run's loss curve, and
  side views of its verify walks before and after (`walk_before/`, `walk_after/`).

Regenerate them after the outputs change:

    bash scripts/main.sh
    .venv/bin/newtonjax climb --steps 8 --seconds 60 --out out/climb --no-animation
    .venv/bin/newtonjax tune configs/tune_arm.toml --out out/tune_arm
    .venv/bin/newtonjax tune configs/tune_walk_time_in_air.toml --out out/tune_tia   # ~20 min
    .venv/bin/python scripts/make_figures.py
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import ConvexHull  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import newtonjax as nj  # noqa: E402
from newtonjax._animate import _body_color, _quat_matrices, shape_quads  # noqa: E402
from newtonjax._output import atomic_path  # noqa: E402


def _silhouettes(model, pos, quat):
    """Per body, the x-z outline of its shape at one instant (a convex polygon)."""
    rot = _quat_matrices(quat)
    out = []
    for b, shape in enumerate(model.shapes):
        pts = shape_quads(shape).reshape(-1, 3) @ rot[b].T + pos[b]
        xz = pts[:, [0, 2]]
        out.append(xz[ConvexHull(xz).vertices])
    return out


def _side_view(ax, model, data, k):
    """One x-z panel: each body's silhouette at record `k` of a trajectory npz, the ground,
    and the contact points that carry weight (normal force above 1 N), framed on the pelvis."""
    pos, quat = data["pos"][k], data["quat"][k]
    for b, poly in enumerate(_silhouettes(model, pos, quat)):
        ax.fill(poly[:, 0], poly[:, 1], color=_body_color(model.body_names[b], b), alpha=0.85, lw=0.5, ec="k")
    cx = float(pos[0, 0])
    ax.axhline(0.0, color="0.4", lw=1)
    cbody = np.asarray(model.contact_bodies[0])
    fn = np.linalg.norm(data["contact_force"][k].reshape(len(cbody), -1), axis=-1)
    pts = np.einsum("cij,cj->ci", _quat_matrices(quat)[cbody], np.asarray(model.contact_local)) + pos[cbody]
    on = fn > 1.0
    ax.plot(pts[on, 0], pts[on, 2], "^", color="k", ms=4)
    ax.set(xlim=(cx - 0.7, cx + 0.7), ylim=(-0.05, 1.95), aspect="equal", title=f"t = {data['t'][k]:.2f} s")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x (m)", fontsize=8)


def walk_stride(run: pathlib.Path, path: pathlib.Path, panels: int = 6):
    """Six side views across the last whole stride of the run (strike to strike of one foot)."""
    data = np.load(run / "trajectory.npz")
    metrics = json.loads((run / "metrics.json").read_text())
    model = nj.load_model("biped")
    t = data["t"]
    left = [ti for ti, side in zip(metrics["heel_strike_times"], metrics["heel_strike_sides"]) if side == "left"]
    if len(left) >= 2:
        t0, t1 = left[-2], left[-1]
        span = f"one stride, left heel strike to left heel strike, t = {t0:.2f} to {t1:.2f} s"
    else:
        t0, t1 = t[-1] - 2.5, t[-1]
        span = f"the last 2.5 s, t = {t0:.2f} to {t1:.2f} s"
    times = np.linspace(t0, t1, panels)
    fig, axes = plt.subplots(1, panels, figsize=(2.0 * panels, 3.6), sharey=True, constrained_layout=True)
    for ax, ti in zip(axes, times):
        _side_view(ax, model, data, int(np.argmin(np.abs(t - ti))))
    axes[0].set_ylabel("z (m)", fontsize=8)
    fig.suptitle(f"newtonjax walk: {span}; {metrics['distance']:.2f} m in {metrics['sim_time']:.0f} s, "
                 f"step {metrics['step_length']:.2f} m, {'fell' if metrics['fell'] else 'no fall'}", fontsize=9)
    with atomic_path(path, force=True) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


def climb_stairs(run: pathlib.Path, path: pathlib.Path, poses: int = 9):
    """The figure on the staircase at `poses` instants, one side view (x-z), from the
    first heel strike on a tread to the end of the run."""
    data = np.load(run / "trajectory.npz")
    metrics = json.loads((run / "metrics.json").read_text())
    stairs = metrics["stairs"]
    model = nj.load_model("biped")
    t, pos, quat = data["t"], data["pos"], data["quat"]
    feet = [model.body_index(f"{s}_foot") for s in ("left", "right")]
    up = np.flatnonzero(pos[:, feet, 2].max(1) > pos[0, feet, 2].max() + 0.5 * stairs["rise"])
    t0 = float(t[up[0]]) if len(up) else float(t[0])
    fig, ax = plt.subplots(figsize=(11, 4.6), constrained_layout=True)
    x0, run_, rise, n = stairs["start"], stairs["run"], stairs["rise"], stairs["steps"]
    x_end = float(pos[-1, :, 0].max()) + 0.6
    ax.fill_between([x0 - 1.0, x0], [0, 0], [-0.02, -0.02], color="0.55")
    for k in range(n):
        right = x0 + (k + 1) * run_ if k < n - 1 else max(x_end, x0 + n * run_)
        ax.fill([x0 + k * run_, right, right, x0 + k * run_], [0, 0, (k + 1) * rise, (k + 1) * rise],
                color="0.8", ec="0.55", lw=0.6, zorder=0)
    for j, ti in enumerate(np.linspace(t0, float(t[-1]), poses)):
        k = int(np.argmin(np.abs(t - ti)))
        for b, poly in enumerate(_silhouettes(model, pos[k], quat[k])):
            ax.fill(poly[:, 0], poly[:, 1], color=_body_color(model.body_names[b], b), alpha=0.8, lw=0.4, ec="k")
        ax.text(float(pos[k, 0, 0]), float(pos[k, 0, 2]) + 0.45, f"{t[k]:.0f} s", ha="center", fontsize=7)
    ax.set(xlim=(x0 - 1.0, x_end), ylim=(-0.05, n * rise + 2.1), aspect="equal", xlabel="x (m)", ylabel="z (m)")
    ax.set_title(f"newtonjax climb: {n} steps of {rise:.2f} m x {run_:.2f} m, "
                 f"COM up {metrics['height_gained']:.2f} m in {metrics['sim_time']:.0f} s, "
                 f"{metrics['steps']} heel strikes, {'fell' if metrics['fell'] else 'no fall'}", fontsize=9)
    with atomic_path(path, force=True) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


def tune_loss(run: pathlib.Path, path: pathlib.Path):
    """The loss at each accepted point of a tuning run (a rejected trial step keeps the
    point, and is counted in the title); the first and the best point carry their params."""
    entries = json.loads((run / "history.json").read_text())["iterations"]
    ok = [e for e in entries if e.get("accepted", True) and e.get("loss") is not None]
    rejected = len(entries) - len(ok)
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    fig, ax = plt.subplots(figsize=(6, 3.4), constrained_layout=True)
    ax.semilogy([e["iteration"] for e in ok], [e["loss"] for e in ok], "o-", ms=4)
    best = min(ok, key=lambda e: e["loss"])
    for e, where, ha in ((ok[0], (8, -4), "left"), (best, (6, -12), "left")):
        shown = ", ".join(f"{k} {v:.3g}" for k, v in e["params"].items())
        ax.annotate(shown, (e["iteration"], e["loss"]), textcoords="offset points", xytext=where, fontsize=7,
                    ha=ha)
    ax.set(xlabel="iteration", ylabel="loss")
    ax.set_title(f"newtonjax tune {run.name} ({summary.get('solver', '')}): {len(ok)} accepted points, "
                 f"{rejected} rejected trial steps", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    with atomic_path(path, force=True) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path


def tune_before_after(run: pathlib.Path, path: pathlib.Path, panels: int = 6):
    """Side views of the verify walks a biped `newtonjax tune` run writes (`walk_before/`,
    `walk_after/`): one row each, `panels` instants evenly spaced over what each walked (a
    start that falls or blows up ends early)."""
    summary = json.loads((run / "summary.json").read_text())
    model = nj.load_model("biped")
    fig = plt.figure(figsize=(2.0 * panels, 7.6), constrained_layout=True)
    for sub, label in zip(fig.subfigures(2, 1), ("before", "after")):
        row = sub.subplots(1, panels, sharey=True)
        data = np.load(run / f"walk_{label}" / "trajectory.npz")
        t = data["t"]
        for ax, ti in zip(row, np.linspace(t[0], t[-1], panels)):
            _side_view(ax, model, data, int(np.argmin(np.abs(t - ti))))
        s = summary[label]
        w = s["walk"]
        params = ", ".join(f"{k} {v:.3g}" for k, v in s["params"].items())
        if w["diverged"]:
            what = f"falls at {w['time_to_fall']:.2f} s and blows up at {t[-1]:.2f} s"
        elif w["fell"]:
            what = f"falls at {w['time_to_fall']:.2f} s"
        else:
            what = f"no fall in {t[-1]:.0f} s: {w['distance']:.2f} m, {w['steps']} steps, {w['mean_speed']:.3f} m/s"
        name = "start" if label == "before" else "tuned"
        row[0].set_ylabel("z (m)", fontsize=8)
        sub.suptitle(f"{name} ({params}): {what}", fontsize=9)
    fig.suptitle(f"newtonjax tune {summary['config']} ({summary['solver']}): the verify walks", fontsize=10)
    with atomic_path(path, force=True) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--walk", default="out/walk", help="a `newtonjax walk` output folder")
    ap.add_argument("--climb", default="out/climb", help="a `newtonjax climb` output folder")
    ap.add_argument("--tune", default="out/tune_arm", help="a `newtonjax tune` output folder")
    ap.add_argument("--tune-walk", default="out/tune_tia",
                    help="a biped `newtonjax tune` output folder (configs/tune_walk_time_in_air.toml)")
    ap.add_argument("--out", default="docs/img", help="where the pictures go")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for label, folder, fn, name in (("walk", args.walk, walk_stride, "walk_stride.png"),
                                    ("climb", args.climb, climb_stairs, "climb_stairs.png"),
                                    ("tune", args.tune, tune_loss, "tune_loss.png"),
                                    ("biped tune", args.tune_walk, tune_loss, "tune_walk_loss.png"),
                                    ("biped tune", args.tune_walk, tune_before_after, "tune_walk_before_after.png")):
        folder = pathlib.Path(folder)
        if not folder.is_dir():
            print(f"make_figures: skipping {name}: no {label} output in {folder}", file=sys.stderr)
            continue
        print(f"wrote {fn(folder, out / name)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
