"""Batches of candidate parameter sets: one `jax.vmap`-ed rollout evaluates them all, and
with several devices the batch is split across them with `jax.sharding` (JAX's own
multi-device runtime: on CPU, try `XLA_FLAGS=--xla_force_host_platform_device_count=N`).
`multi_start` picks the best candidates of a batch and tunes from them."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._objective import Objective
from ._space import ParamSpace


def batch_sharding(n: int, devices=None):
    """A `NamedSharding` splitting a leading batch axis of size `n` over `devices` (default
    all), or None with one device. `n` must divide evenly (pad the batch otherwise)."""
    devices = jax.devices() if devices is None else list(devices)
    if len(devices) < 2:
        return None
    if n % len(devices):
        raise ValueError(f"a batch of {n} does not split evenly over {len(devices)} devices; "
                         f"use a multiple of {len(devices)}")
    mesh = Mesh(np.array(devices), ("batch",))
    return NamedSharding(mesh, PartitionSpec("batch"))


LOOPS = ("auto", "vmap", "map")


def evaluate_batch(objective: Objective, space: ParamSpace, z_batch, *, devices=None, shard: bool = True,
                   loop: str = "auto"):
    """Losses and metrics of a batch of unconstrained vectors `z_batch` (B, n), in one
    compiled call; sharded over the devices when there are several (and `shard`).

    `loop` says how the batch is run: "vmap" (one batched rollout), "map" (`jax.lax.map`:
    the rollouts one after another, in one compiled loop) or "auto" (the default: "vmap"
    when the batch is sharded or on an accelerator, "map" on a single CPU device). Under
    vmap every `lax.cond` of the step (the event branch, the contact passes beyond the
    second) runs both of its branches for every member, which on one CPU device leaves
    the vmapped walking rollout 2-3x slower per member-step than `lax.map`, which keeps
    the skips (`benchmarks/results_vmap.md`).

    **Returns:** `(losses (B,), {metric: (B,)})` as JAX arrays (sharded like the batch)."""
    if loop not in LOOPS:
        raise ValueError(f"loop must be one of {LOOPS}, not {loop!r}")
    z_batch = jnp.asarray(z_batch, float)
    if z_batch.ndim != 2 or z_batch.shape[1] != space.size:
        raise ValueError(f"z_batch must have shape (B, {space.size}), got {z_batch.shape}")
    sharding = batch_sharding(z_batch.shape[0], devices) if shard else None
    if sharding is not None:
        z_batch = jax.device_put(z_batch, sharding)
    if loop == "auto":
        loop = "vmap" if sharding is not None or jax.default_backend() != "cpu" else "map"
    loss, aux = _batched(objective, space, z_batch, loop)
    return loss, aux["metrics"]


@eqx.filter_jit
def _batched(objective, space, z_batch, loop: str):
    def one(z):
        return objective.loss(space.params(z))

    return jax.vmap(one)(z_batch) if loop == "vmap" else jax.lax.map(one, z_batch)


def sample_unconstrained(space: ParamSpace, n: int, key, spread: float = 1.5):
    """`n` random unconstrained vectors: normal with standard deviation `spread` around 0
    (the middles of two-sided bounds) for bounded parameters, around the base value's
    `z` for others."""
    centre = space.unconstrained(space.base)
    two_sided = jnp.asarray(np.isfinite(space.lower()) & np.isfinite(space.upper()))
    centre = jnp.where(two_sided, 0.0, centre)
    return centre + spread * jax.random.normal(key, (n, space.size))


def starts_around(space: ParamSpace, params0, n: int, key, spread: float = 1.0):
    """`n` unconstrained starts (n, size): `params0` itself first, then `n - 1` drawn normal
    around it with standard deviation `spread` (what `newtonjax tune`'s `[multi_start]`
    section evaluates: a search that begins at the given start and looks around it)."""
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    z0 = space.unconstrained(params0)
    return jnp.concatenate([z0[None], z0 + spread * jax.random.normal(key, (n - 1, space.size))])


def _by_loss(losses):
    """Indices of a batch, least loss first; a non-finite loss (a rollout that blew up)
    counts as worst."""
    losses = np.asarray(losses, float)
    return np.argsort(np.where(np.isfinite(losses), losses, np.inf), kind="stable")


def best_finite(losses) -> int:
    """Index of the least finite loss of a batch (a rollout that blew up counts as worst);
    0 when none is finite."""
    return int(_by_loss(losses)[0])


def multi_start(objective: Objective, space: ParamSpace, z_batch, *, keep: int = 1, devices=None,
                loop: str = "auto", **tune_kwargs):
    """Evaluate a batch of starts (`evaluate_batch`, with its `loop`), then `tune` from the
    `keep` best.

    **Returns:** `(results, losses)`: the `TuneResult`s, best first, and the batch's losses."""
    from ._tune import tune

    losses, _ = evaluate_batch(objective, space, z_batch, devices=devices, loop=loop)
    losses = np.asarray(losses)
    order = _by_loss(losses)[:keep]
    results = [tune(objective, space, space.params(jnp.asarray(z_batch)[i]), **tune_kwargs) for i in order]
    results.sort(key=lambda r: r.loss if np.isfinite(r.loss) else np.inf)
    return results, losses


__all__ = ["batch_sharding", "best_finite", "evaluate_batch", "multi_start", "sample_unconstrained", "starts_around"]
