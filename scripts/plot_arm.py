"""Run the planar-arm control algorithm (`controllers.examples.planar_arm`) and plot it:
the end point's path, the joint angles, and the machines' states over time.

    .venv/bin/python scripts/plot_arm.py out/planar_arm.png [--seconds 3] [--dt 0.001]
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))
import controllers.examples as ex


def end_point(model, traj):
    """The arm's end point (`ex.TIP`) along the trajectory, (T, 3)."""
    b = model.body_index(ex.TIP.body)
    q = np.asarray(traj.quat)[:, b]
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    return np.asarray(traj.pos)[:, b] + R @ np.asarray(ex.TIP.local)


def plot(program, traj, machine, params, path):
    model = program.model
    t = np.asarray(traj.t)
    tip = end_point(model, traj)
    q = np.asarray(traj.joint_q)[:, :, 0]
    arm = np.asarray(machine)[:, 0]
    names = program.state_names("arm")
    hold = np.nonzero(arm == names.index("HOLD"))[0]
    k = hold[0] - 1 if hold.size else len(t) - 1  # the instant the arm machine saw "arrived"
    # The counter adds one at the start of the step after each swing event.
    swings = np.concatenate([[0], np.cumsum(np.asarray(traj.event_fired)[:-1, 0])])

    fig, ax = plt.subplots(2, 2, figsize=(11, 8), constrained_layout=True)
    a = ax[0, 0]
    a.plot(tip[: k + 1, 0], tip[: k + 1, 2], lw=1.5, label="REACH (quintic)")
    a.plot(tip[k:, 0], tip[k:, 2], lw=1, label="HOLD (elbow PD, limp shoulder)")
    target = np.asarray(params.target_a)
    a.plot(*target[[0, 2]], "k*", ms=12, label="target A")
    a.plot(0, 0, "ko", ms=5, label="shoulder")
    a.axvline(float(params.swing_line_x), color="gray", ls=":", lw=1, label="counted crossing line")
    a.set(xlabel="x (m)", ylabel="z (m)", title="end point path (side view)")
    a.set_aspect("equal", adjustable="datalim")
    a.legend(fontsize=8, loc="best")

    a = ax[0, 1]
    for j, name in enumerate(model.joint_names):
        a.plot(t, q[:, j], lw=1.2, label=name)
    a.axhline(float(params.hold_angle), color="gray", ls="--", lw=1, label="elbow hold angle")
    a.axvline(t[k], color="k", ls=":", lw=1)
    a.set(xlabel="t (s)", ylabel="angle (rad)", title="joint angles (from the t = 0 pose)")
    a.legend(fontsize=8, loc="best")

    a = ax[1, 0]
    a.step(t, arm, where="post", lw=1.5)
    a.set_yticks(range(len(names)), names)
    a.set(xlabel="t (s)", title="machine 'arm'")

    a = ax[1, 1]
    a.step(t, swings, where="post", lw=1.5, color="C2")
    fired = np.nonzero(np.asarray(traj.event_fired)[:, 0])[0]
    for i in fired:
        a.axvline(np.asarray(traj.event_time)[i, 0], color="C3", lw=0.8, alpha=0.6)
    a.set(xlabel="t (s)", ylabel="swings", title="machine 'counter': 'swings' (red: event times)")

    fig.suptitle("planar arm: move_to_target A, then set_angle_with_pd on the elbow; a second machine counts swings")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=pathlib.Path, help="where to save the plot (PNG)")
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--dt", type=float, default=1e-3)
    args = parser.parse_args(argv)
    params = ex.ArmParams()
    program, final, traj, machine = ex.planar_arm(params, n_steps=round(args.seconds / args.dt), dt=args.dt)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot(program, traj, machine, params, args.out)
    swings = int(final.control.vars[program.var_names.index("swings")])
    print(f"wrote {args.out}: arm in {program.state_names('arm')[int(machine[-1, 0])]}, {swings} swings counted")


if __name__ == "__main__":
    main()
