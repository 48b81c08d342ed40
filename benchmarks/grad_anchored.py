"""Loss + gradient through the walk, anchored and not, against the forward (issue 6).

The walk with `--launch-time` over `--seconds`; the loss reads the motion (speed, torso
pitch, fall: `tuning` terms), its gradient is over `time_in_air`, `balance_kp` and
`step_length`. Timed side by side, interleaved (`_common.interleave`):

- `forward`: the loss of a plain rollout;
- `anchored`: `Scenario.anchors` (a plain rollout) and then `value_and_grad` along it
  (chunks of one step);
- `checkpointed`: `value_and_grad` through the checkpointed rollout (chunks of 50), unanchored.

Reports each one's loss next to the forward's: anchored, the loss is the forward's;
unanchored, the program compiled for differentiation may walk another way.

    .venv/bin/python benchmarks/grad_anchored.py [--seconds 5] [--launch-time 2.5] [--repeats 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _here]  # benchmarks/controllers.py
sys.path.insert(0, os.path.dirname(_here))
sys.path.insert(1, _here)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import _common as common  # noqa: E402
import newtonjax as nj  # noqa: E402
import tuning  # noqa: E402
from controllers.walking import hand_set_params, walking_program  # noqa: E402

NAMES = ("time_in_air", "balance_kp", "step_length")
TERMS = [tuning.Term("speed", target=0.1, scale=0.1), tuning.Term("torso_pitch", scale=0.05),
         tuning.Term("fall", kind="max", scale=0.1)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--launch-time", type=float, default=2.5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    if args.repeats < 2:
        ap.error(f"--repeats must be at least 2, got {args.repeats}")

    prog = walking_program(nj.load_model("biped"))
    space = tuning.ParamSpace(hand_set_params(launch_time=args.launch_time), [tuning.Bounded(n) for n in NAMES])
    n = int(round(args.seconds / 1e-3))
    plain, anchored, ckpt = (tuning.Objective(tuning.Scenario(prog, n, 1e-3, checkpoint=c), TERMS)
                             for c in (None, 1, 50))

    def loss(obj, z, A=None):
        res = obj.evaluate(space.params(z), anchors=A)[0]
        return jnp.sum(res * res)

    z0 = space.unconstrained(space.base)
    fwd = jax.jit(lambda z: loss(plain, z))
    anchors = jax.jit(lambda z: anchored.scenario.anchors(space.params(z)))
    vg_anchored = jax.jit(jax.value_and_grad(lambda z, A: loss(anchored, z, A)))
    vg_ckpt = jax.jit(jax.value_and_grad(lambda z: loss(ckpt, z)))
    box = {}

    def run_anchored():
        box["anchored"] = vg_anchored(z0, anchors(z0))
        return box["anchored"]

    def run_ckpt():
        box["checkpointed"] = vg_ckpt(z0)
        return box["checkpointed"]

    def run_fwd():
        box["forward"] = fwd(z0)
        return box["forward"]

    timed = common.interleave({"forward": common.Case(common.timed_call(run_fwd), 1),
                               "anchored": common.Case(common.timed_call(run_anchored), 1),
                               "checkpointed": common.Case(common.timed_call(run_ckpt), 1)},
                              args.repeats, peer="forward")
    value = float(box["forward"])
    out = {"args": vars(args), "machine": common.machine_info(), "forward_loss": value, "cases": {}}
    print(f"\nwalk, launch {args.launch_time} s, {args.seconds} s; loss: speed, torso pitch, fall; "
          f"gradient over {', '.join(NAMES)}; median [min, max] of {args.repeats} runs\n")
    print("| case | compile (s) | run (s) | / forward | loss | loss - forward's | gradient |")
    print("|---|---|---|---|---|---|---|")
    for k, t in timed.items():
        v, g = (box[k], None) if k == "forward" else box[k]
        v = float(v)
        grad = None if g is None else np.asarray(g).tolist()
        out["cases"][k] = {"compile_s": t["compile_s"], "median_s": t["median_s"], "min_s": t["min_s"],
                           "max_s": t["max_s"], "ratio_vs_forward": t.get("ratio_vs_peer"), "loss": v,
                           "loss_minus_forward": v - value, "gradient": grad}
        ratio = "" if k == "forward" else f"{t['ratio_vs_peer']:.2f}x"
        gtxt = "" if grad is None else "[" + ", ".join(f"{x:.6g}" for x in grad) + "]"
        print(f"| {k} | {t['compile_s']:.0f} | {t['median_s']:.2f} [{t['min_s']:.2f}, {t['max_s']:.2f}] | {ratio} "
              f"| {v:.12g} | {v - value:+.2e} | {gtxt} |")
    if args.json:
        common.write_json(args.json, out)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
