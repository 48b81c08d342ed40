"""Writing results: whole files or nothing (temporary file, then rename)."""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import tempfile

import numpy as np

from ._model import Model
from ._step import Trajectory


class OutputExistsError(FileExistsError):
    """An output file exists and overwriting was not asked for."""


def check_writable(path, force: bool = False) -> pathlib.Path:
    """Refuse to overwrite an existing file unless `force`; create the parent folder."""
    path = pathlib.Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path} exists; pass --force (force=True) to overwrite it")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def atomic_path(path, force: bool = False):
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds.

    Refuses an existing `path` unless `force` (`OutputExistsError`); the temporary file is
    synced to disk before the rename and removed if the block fails, so `path` holds the
    old file or the whole new one, never part of one.
    """
    path = check_writable(path, force)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    # mkstemp makes the file private (0600); give it the mode a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield pathlib.Path(tmp)
        # On disk before the rename, so a crash leaves the old file or the whole new one.
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


EVENT_DTYPE = np.dtype([("time", "f8"), ("kind", "U16"), ("body", "U64"), ("other", "U64"), ("slot", "i4")])


def events_array(model: Model, traj: Trajectory) -> np.ndarray:
    """The event log as a structured array (time, kind, body, other, slot): loads without pickle."""
    from ._events import event_log

    rows = [(e["time"], e["kind"], e["bodies"][0], e["bodies"][1], e["slot"]) for e in event_log(model, traj)]
    return np.array(rows, dtype=EVENT_DTYPE)


def trajectory_arrays(model: Model, traj: Trajectory, **extra) -> dict[str, np.ndarray]:
    """The npz fields of a trajectory (see `save_trajectory`)."""
    arrays = {
        "t": np.asarray(traj.t),
        "body_names": np.array(model.body_names),
        "body_mass": np.asarray(model.mass),
        "pos": np.asarray(traj.pos),
        "quat": np.asarray(traj.quat),
        "vel": np.asarray(traj.vel),
        "omega": np.asarray(traj.omega),
        "energy": np.asarray(traj.energy),
        "constraint_error": np.asarray(traj.constraint_error),
        "residual": np.asarray(traj.residual),
        "joint_names": np.array(model.joint_names),
        "joint_kinds": np.array(model.joint_kinds),
        "joint_q": np.asarray(traj.joint_q),
        "joint_wrench": np.asarray(traj.joint_wrench),
        "contact_force": np.asarray(traj.contact_force),
        "contact_mode": np.asarray(traj.contact_mode),
        "contact_settled": np.asarray(traj.settled),
        "events": events_array(model, traj),
    }
    arrays.update({k: np.asarray(v) for k, v in extra.items()})
    return arrays


def save_trajectory(path, model: Model, traj: Trajectory, *, force: bool = False, **extra) -> pathlib.Path:
    """Write a trajectory as an npz, atomically.

    **Arguments:**
    - `path`: the `.npz` file.
    - `model`, `traj`: what was simulated and its record.
    - `force`: overwrite an existing file.
    - `extra`: more arrays to store.

    **Returns:** the path. Fields: `t` (T,), `body_names` (N,), `body_mass` (N,), `pos`
    (T,N,3), `quat` (T,N,4 wxyz), `vel` (T,N,3), `omega` (T,N,3, world frame), `energy` (T,),
    `constraint_error` (T,), `residual` (T,), `joint_names`, `joint_kinds`, `joint_q`
    (T,J,3), `joint_wrench` (T,J,6), `contact_force` (T,K,3, on the body, world axes),
    `contact_mode` (T,K: 0 off, 1 stick, 2 slide), `contact_settled` (T,), `events`
    (structured: time, kind, body, other, slot).
    """
    with atomic_path(path, force) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **trajectory_arrays(model, traj, **extra))
    return pathlib.Path(path)


def save_json(path, data, *, force: bool = False) -> pathlib.Path:
    """Write JSON atomically."""
    with atomic_path(path, force) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    return pathlib.Path(path)
