import os
import pathlib

import jax

jax.config.update("jax_enable_x64", True)

# Compiled programs are kept on disk (newtonjax.enable_compile_cache), in the checkout's
# .cache/jax unless NEWTONJAX_CACHE_DIR says otherwise: test modules that compile the same
# rollout again (after the per-module cache clearing below), and the command-line tests'
# subprocesses, which inherit the variable, load it instead of compiling it.
os.environ.setdefault("NEWTONJAX_CACHE_DIR", str(pathlib.Path(__file__).resolve().parent.parent / ".cache" / "jax"))

import newtonjax  # noqa: E402

newtonjax.enable_compile_cache()


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes over a minute (a long rollout or its own compile); -m 'not slow' skips it")


import gc  # noqa: E402

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_code():
    """Drop JAX's compiled executables after each test module: the whole suite in one
    process otherwise holds every module's compiled rollouts at once (the biped's are
    large), and XLA ran out of room compiling the last ones."""
    yield
    jax.clear_caches()
    gc.collect()


# The longest test files first (from an empty compile cache, 2026-12-21: the slow biped
# gradients and limit cycle 14 min, contact 10, the command-line walks 7). With two
# workers taking whole files in collection order (`scripts/test.sh`: `--dist loadfile
# --no-loadscope-reorder`), no long file starts last and runs alone at the end, as the
# two-test slow file did under xdist's own order (the files with the most tests first).
LONGEST_FIRST = ("test_tuning_slow.py", "test_contact.py", "test_walk_cli.py", "test_tuning.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
