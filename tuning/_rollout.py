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
    Forward mode (`jax.jvp`) needs no tape and is unaffected.

    `anchor`: every `run` first rolls out plainly (no derivatives) and then differentiates
    along that motion, chunk by chunk (`Scenario.anchors`; chunks of `checkpoint` steps,
    1 if None): the loss's value and its derivatives, in either mode, then describe one
    walk."""

    program: object = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    pushes: tuple = eqx.field(static=True, default=())
    checkpoint: int | None = eqx.field(static=True, default=None)
    anchor: bool = eqx.field(static=True, default=False)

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
        return Scenario(self.program, int(n_steps), self.dt, self.pushes, self.checkpoint, self.anchor)

    @property
    def _chunk(self) -> int | None:
        """Steps per checkpoint chunk (None: the plain scan)."""
        if self.anchor and self.checkpoint is None:
            return 1
        return self.checkpoint if self.checkpoint is not None and self.checkpoint < self.n_steps else None

    def _anchor_chunk(self) -> int:
        """The chunk that anchors are taken at, or the error saying there is none."""
        if self._chunk is None:
            raise ValueError("anchors need a checkpointed scenario (checkpoint < n_steps, or anchor=True): "
                             f"checkpoint is {self.checkpoint}, n_steps {self.n_steps}")
        return self._chunk

    def run(self, params, anchors=None) -> Rollout:
        """Roll the program out with `params` (jittable, differentiable in `params`).

        `anchors` (from `Scenario.anchors`, needs `checkpoint`): start every chunk from the
        state a plain forward run reached there, carrying only the derivatives through the
        chunks. See `Scenario.anchors`."""
        prog = self.program
        state = prog.init_state(params)
        if anchors is None and self.anchor:
            anchors = self.anchors(params)
        chunk = self._chunk if anchors is None else self._anchor_chunk()
        if chunk is None:
            final, traj, machine = prog.rollout(state, self.n_steps, self.dt, params, self.pushes)
        else:
            final, traj, machine = _checkpointed(prog, state, self.n_steps, self.dt, params, self.pushes,
                                                 chunk, anchors)
        return Rollout(prog.model, traj, machine, final, params)

    def anchors(self, params):
        """The state at the start of every checkpoint chunk of a plain forward run (no
        derivatives), for `run(params, anchors=...)`.

        A rollout compiled for differentiation rounds differently from the forward one,
        and past a heel strike the walk amplifies rounding into another motion: the
        gradient would then describe a different walk from the one the loss scored, and
        forward and reverse mode, rounding differently again, describe two more. With
        anchors, each chunk restarts from this run's state (its values) while the
        derivatives flow on from the chunk before (the chain rule through every chunk), so
        value and derivatives belong to one motion, whichever mode computes them; the
        rounding of a recomputed chunk can only act within that chunk. Compute them once
        per parameter set, in their own jitted call, and pass the same anchors to every
        derivative."""
        chunk = self._anchor_chunk()
        params = jax.lax.stop_gradient(params)
        prog, dt, pushes = self.program, self.dt, self.pushes

        def one(st, _):
            return prog.step(st, dt, params, pushes)[0], None

        def block(st, _):
            return jax.lax.scan(one, st, None, length=chunk)[0], st

        n_chunks, rest = divmod(self.n_steps, chunk)
        last, starts = jax.lax.scan(block, prog.init_state(params), None, length=n_chunks)
        if rest:
            starts = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), starts, last)
        return starts


@jax.custom_jvp
def _take(state_leaf, anchor_leaf):
    """`anchor_leaf`'s value with `state_leaf`'s derivative."""
    return anchor_leaf


@_take.defjvp
def _take_jvp(primals, tangents):
    return primals[1], tangents[0]


def _anchored(state, anchor):
    """`anchor`'s values with `state`'s derivatives (integer and boolean leaves: `anchor`'s)."""
    def leaf(s, a):
        return _take(s, a) if jnp.issubdtype(jnp.result_type(s), jnp.inexact) else a
    return jax.tree.map(leaf, state, anchor)


def _checkpointed(prog, state, n_steps, dt, params, pushes, chunk, anchors=None):
    model, eqs = prog.model, prog.equations

    @jax.checkpoint
    def one(st, _):
        new, info = prog.step(st, dt, params, pushes)
        rec = _record(model, eqs, new, info)
        rec["constraint_error"] = jnp.where(new.control.diverged, jnp.inf, rec["constraint_error"])
        return new, (rec, new.control.machine)

    @jax.checkpoint
    def block(st, anchor):
        if anchor is not None:
            st = _anchored(st, anchor)
        return jax.lax.scan(one, st, None, length=chunk)

    n_chunks, rest = divmod(n_steps, chunk)
    if anchors is None:
        st, (recs, machine) = jax.lax.scan(block, state, None, length=n_chunks)
    else:
        head = jax.tree.map(lambda a: a[:n_chunks], anchors)
        st, (recs, machine) = jax.lax.scan(block, state, head)
    flat = (lambda a: a.reshape((a.shape[0] * a.shape[1],) + a.shape[2:]))
    recs = jax.tree.map(flat, recs)
    machine = flat(machine)
    if rest:
        if anchors is not None:
            st = _anchored(st, jax.tree.map(lambda a: a[n_chunks], anchors))
        st, (r2, m2) = jax.lax.scan(one, st, None, length=rest)
        recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), recs, r2)
        machine = jnp.concatenate([machine, m2])
    first = _record(model, eqs, state, None)
    traj = Trajectory(**{k: jnp.concatenate([jnp.asarray(first[k])[None], recs[k]]) for k in first})
    return st, traj, jnp.concatenate([state.control.machine[None], machine])


__all__ = ["Rollout", "Scenario"]
