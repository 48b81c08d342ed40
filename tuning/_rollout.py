"""The rollout a loss is computed from: a control program run from its initial state for a
horizon, plainly (`Program.rollout`) or with reverse mode's tape bounded by checkpointing
chunks of steps (`jax.checkpoint`, DESIGN.md section 6)."""

from __future__ import annotations

import dataclasses
import types

import equinox as eqx
import jax
import jax.numpy as jnp

from newtonjax._step import Trajectory, _record

from . import metrics as M

TORSO = "torso"  # the body whose fall `Scenario.stop_at_fall` stops the rollout at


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
    walk.

    `stop_at_fall`: from the first step that starts with the figure fallen (its `torso`
    body's COM below `fall_height` above the terrain, the parameters' own or
    `metrics.FALL_HEIGHT_FRACTION` of its initial height, or tilted past 60 deg: the
    torso's part of `gait_metrics`' fall), every step keeps the state as it was, the clock aside. The
    fall stays in the loss (the records after it are of a fallen figure), but what the
    fall does afterwards, often a blow-up whose derivatives overflow, does not reach the
    derivatives. It is the loss's rollout that stops, not the physics that changes:
    before the fall every step is the program's own (though compiled into another
    program, so rounded differently from a walk).

    `truncate` (with `anchor` and `checkpoint`): the derivatives do not flow from one chunk
    into the next. Each chunk restarts from its anchor held fixed, so a derivative is the
    sum over chunks of what the parameters do within `checkpoint` steps from where the
    walk was (truncated back-propagation through time). The full derivative also carries
    every chunk's change of state into all later ones, and through a walk's heel strikes
    that grows with the horizon like the motion's own sensitivity to its start."""

    program: object = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    pushes: tuple = eqx.field(static=True, default=())
    checkpoint: int | None = eqx.field(static=True, default=None)
    anchor: bool = eqx.field(static=True, default=False)
    stop_at_fall: bool = eqx.field(static=True, default=False)
    truncate: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        if self.n_steps < 1:
            raise ValueError(f"n_steps must be at least 1, got {self.n_steps}")
        if not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.checkpoint is not None and self.checkpoint < 1:
            raise ValueError(f"checkpoint must be a positive number of steps (or None), got {self.checkpoint}")
        if self.truncate and not (self.anchor and self.checkpoint is not None and self.checkpoint < self.n_steps):
            raise ValueError("truncate needs anchor and a checkpoint (the window, in steps) shorter than the horizon: "
                             f"anchor is {self.anchor}, checkpoint {self.checkpoint}, n_steps {self.n_steps}")
        if self.stop_at_fall and TORSO not in self.program.model.body_names:
            raise ValueError(f"stop_at_fall needs a body named {TORSO!r} to fall; the model's bodies are "
                             f"{', '.join(self.program.model.body_names)}")

    @property
    def seconds(self) -> float:
        """The horizon (s)."""
        return self.n_steps * self.dt

    def with_steps(self, n_steps: int) -> Scenario:
        """The same scenario over another horizon."""
        return dataclasses.replace(self, n_steps=int(n_steps))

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
        step = self._stepper(params, state)
        if chunk is None and step is None:
            final, traj, machine = prog.rollout(state, self.n_steps, self.dt, params, self.pushes)
        else:
            final, traj, machine = _checkpointed(prog, state, self.n_steps, chunk or self.n_steps,
                                                 anchors, step or self._plain_step(params),
                                                 checkpointed=chunk is not None, truncate=self.truncate)
        return Rollout(prog.model, traj, machine, final, params)

    def _plain_step(self, params):
        prog, dt, pushes = self.program, self.dt, self.pushes
        return lambda st: prog.step(st, dt, params, pushes)

    def _stepper(self, params, state0):
        """The step of a `stop_at_fall` rollout (None without it)."""
        if not self.stop_at_fall:
            return None
        model, plain = self.program.model, self._plain_step(params)
        fh = M.fall_height_of(model, params, _one(state0), TORSO)

        def step(st):
            new, info = plain(st)
            down = M.fall_margin(model, _one(st), fh, torso=TORSO)[0] > 0
            kept = jax.tree.map(lambda old, nw: jnp.where(down, old, nw), st, new)
            return dataclasses.replace(kept, t=new.t, n_steps=new.n_steps), info
        return step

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
        state0 = self.program.init_state(params)
        step = self._stepper(params, state0) or self._plain_step(params)

        def one(st, _):
            return step(st)[0], None

        def block(st, _):
            return jax.lax.scan(one, st, None, length=chunk)[0], st

        n_chunks, rest = divmod(self.n_steps, chunk)
        last, starts = jax.lax.scan(block, state0, None, length=n_chunks)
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


def _one(state):
    """A state's bodies as a one-record trajectory, for the metrics' geometry."""
    b = state.bodies
    return types.SimpleNamespace(pos=b.pos[None], quat=b.quat[None])


def _checkpointed(prog, state, n_steps, chunk, anchors, step, checkpointed=True, truncate=False):
    """`n_steps` of `step` in chunks of `chunk` (`jax.checkpoint`ed, each chunk restarting from
    its anchor where `anchors` are given, `truncate`: with no derivative carried in;
    `checkpointed=False`: one plain scan)."""
    restart = (lambda st, a: jax.lax.stop_gradient(a)) if truncate else _anchored
    model, eqs = prog.model, prog.equations
    ck = jax.checkpoint if checkpointed else (lambda f: f)

    @ck
    def one(st, _):
        new, info = step(st)
        rec = _record(model, eqs, new, info)
        rec["constraint_error"] = jnp.where(new.control.diverged, jnp.inf, rec["constraint_error"])
        return new, (rec, new.control.machine)

    @ck
    def block(st, anchor):
        if anchor is not None:
            st = restart(st, anchor)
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
            st = restart(st, jax.tree.map(lambda a: a[n_chunks], anchors))
        st, (r2, m2) = jax.lax.scan(one, st, None, length=rest)
        recs = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), recs, r2)
        machine = jnp.concatenate([machine, m2])
    first = _record(model, eqs, state, None)
    traj = Trajectory(**{k: jnp.concatenate([jnp.asarray(first[k])[None], recs[k]]) for k in first})
    return st, traj, jnp.concatenate([state.control.machine[None], machine])


__all__ = ["Rollout", "Scenario"]
