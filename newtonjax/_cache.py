"""JAX's persistent compilation cache, set up for newtonjax's long compiles.

The walking program's rollout takes 35-50 s to compile on a 2-core CPU, most of it in
XLA. JAX can keep compiled executables on disk, keyed by the program, the JAX version and
the backend, so that a second run of the same program skips XLA's part (tracing and
lowering still run). The `newtonjax` command line turns it on; a notebook or script calls
`enable_compile_cache()` before its first compile.
"""

from __future__ import annotations

import os
import pathlib
import warnings

import jax

ENV_DIR = "NEWTONJAX_CACHE_DIR"  # where the cache lives (overrides the default)
ENV_SWITCH = "NEWTONJAX_COMPILE_CACHE"  # "0" turns the cache off


def default_cache_dir() -> pathlib.Path:
    """`$NEWTONJAX_CACHE_DIR`, else `$XDG_CACHE_HOME/newtonjax/jax`, else `~/.cache/newtonjax/jax`."""
    if os.environ.get(ENV_DIR):
        return pathlib.Path(os.environ[ENV_DIR]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(base).expanduser() / "newtonjax" / "jax"


def cache_disabled_by_env() -> bool:
    """Whether `NEWTONJAX_COMPILE_CACHE=0` (or "off", "false", "no") asks for no cache."""
    return os.environ.get(ENV_SWITCH, "").strip().lower() in ("0", "off", "false", "no")


DEFAULT_MAX_BYTES = 2 * 2**30  # the folder is kept under this by evicting the least recently used


def _date_orphans(folder: pathlib.Path) -> int:
    """Give every entry without its access-time file one (the entry's modification time).

    With a size limit, JAX reads the `KEY-atime` file of every `KEY-cache` entry before it
    stores a new one, and a single entry without it makes every later store fail
    (`FileNotFoundError`, reported as a warning; jax-ml/jax#39880, fixed after JAX 0.10).
    Such entries come from runs without a size limit (`max_bytes=-1`, or no `filelock`),
    which write no access times, or from a run killed between the two writes. Returns how
    many were dated."""
    dated = 0
    for entry in folder.glob("*-cache"):
        atime = entry.with_name(entry.name.removesuffix("-cache") + "-atime")
        if atime.exists():
            continue
        try:
            atime.write_bytes(entry.stat().st_mtime_ns.to_bytes(8, "little"))
            dated += 1
        except OSError:  # read-only or racing with `newtonjax cache clear`: JAX will say so
            pass
    return dated


def enable_compile_cache(path=None, *, min_compile_seconds: float = 1.0,
                         max_bytes: int = DEFAULT_MAX_BYTES) -> pathlib.Path | None:
    """Keep compiled executables on disk, so that later runs of the same program skip XLA.

    **Arguments:**
    - `path`: the cache folder (default: `default_cache_dir()`); created if missing.
    - `min_compile_seconds`: only compiles at least this long are stored (JAX's
      `jax_persistent_cache_min_compile_time_secs`).
    - `max_bytes`: the folder's size limit; JAX evicts the least recently used entries
      beyond it (`jax_compilation_cache_max_size`; -1 for no limit). A walking rollout's
      entry is about 1 MB.

    **Returns:** the folder, or None when `NEWTONJAX_COMPILE_CACHE=0` or the folder cannot
    be created (a warning says why; the run goes on without the cache). Call it before the
    first compile: JAX reads the setting once.
    """
    if cache_disabled_by_env():
        return None
    folder = pathlib.Path(path).expanduser() if path is not None else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        warnings.warn(f"newtonjax: no compilation cache: cannot create {folder}: {err}", stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    try:  # JAX evicts with file locks; without the package the folder is left unbounded
        import filelock  # noqa: F401

        jax.config.update("jax_compilation_cache_max_size", int(max_bytes))
        if int(max_bytes) >= 0:
            _date_orphans(folder)
    except ImportError:
        warnings.warn("newtonjax: the compilation cache has no size limit: install `filelock` for one", stacklevel=2)
    return folder
