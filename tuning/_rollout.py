"""The rollout a loss is computed from: a control program run from its initial state for a
horizon, plainly (`Program.rollout`) or with reverse mode's tape bounded by checkpointing
chunks of steps (`jax.checkpoint`, DESIGN.md section 6)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from newtonjax._step import Trajectory, _record


class Rollout(eqx.Module):
    """What a metric sees: the model, the recorded `Trajectory` (T = n_steps + 1 records),
    the machines' states (T, n_machines), the final state and the parameters."""

    model: object
    traj: Trajectory
    machine: jax.Array
    final: object
    params: object


class Scenario(eqx.Module):
    """A rollout to evaluate parameters on: `program` (a `controllers.Program`) run for
    `n_steps` of `dt` from its initial state, with `pushes` (`Program.step`'s tuples).

    `checkpoint`: steps per `jax.checkpoint` chunk (None: the plain scan, whose reverse mode
    tapes every step: about 70 MB a step for the biped, 70 GB for a 1 s rollout). With it,
    reverse mode stores one state per chunk, and on the way back recomputes a chunk storing
    one state per step, then each step's tape alone (each step is checkpointed too): memory
    ~ (n_steps / chunk + chunk) states + one step's tape, for about two more forward passes.
    Forward mode (`jax.jvp`) needs no tape and is unaffected."""

    program: object = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    pushes: tuple = eqx.field(static=True, default=())
    checkpoint: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.n_steps < 1:
            raise ValueError(f"n_steps must be at least 1, got {self.n_steps}")
        if not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.checkpoint is not None and self.checkpoint < 1:
            raise ValueError(f"checkpoint must be a positive number of steps (or None), got {self.checkpoint}")

    @property
    def seconds(self) -> float:
        """The horizon (s)."""
        return self.n_steps * self.dt

    def with_steps(self, n_steps: int) -> Scenario:
        """The same scenario over another horizon."""
        return Scenario(self.program, int(n_steps), self.dt, self.pushes, self.checkpoint)

    def run(self, params) -> Rollout:
        """Roll the program out with `params` (jittable, differentiable in `params`)."""
        prog = self.program
        state = prog.init_state(params)
        if self.checkpoint is None or self.checkpoint >= self.n_steps:
            final, traj, machine = prog.rollout(state, self.n_steps, self.dt, params, self.pushes)
        else:
            final, traj, machine = _checkpointed(prog, state, self.n_steps, self.dt, params, self.pushes,
                                                 self.checkpoint)
        return Rollout(prog.model, traj, machine, final, params)


def _checkpointed(prog, state, n_steps, dt, params, pushes, chunk):
    model, eqs = prog.model, prog.equations

    @jax.checkpoint
    def one(st, _):
        new, info = prog.step(st, dt, params, pushes)
        rec = _record(model, eqs, new, info)
        rec["constraint_error"] = jnp.where(new.control.diverged, jnp.inf, rec["constraint_error"])
        return new, (rec, new.control.machine)

    @jax.checkpoint
    def block(st, _):
        return jax.lax.scan(one, st, None, length=chunk)

    n_chunks, rest = divmod(n_steps, chunk)
    st, (recs, machine) = jax.lax.scan(block, state, None, length=n_chunks)
    flat = (lambda a: a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:]))
    recs = jax.tree.map(flat, recs)
    machine = flat(machine)
    if rest:
        st, (r2, m2) = jax.lax.scan(one, st, None, length=rest)
        recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), recs, r2)
        machine = jnp.concatenate([machine, m2])
    first = _record(model, eqs, state, None)
    traj = Trajectory(**{k: jnp.concatenate([jnp.asarray(first[k])[None], recs[k]]) for k in first})
    return st, traj, jnp.concatenate([state.control.machine[None], machine])


__all__ = ["Rollout", "Scenario"]
