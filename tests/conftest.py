import jax

jax.config.update("jax_enable_x64", True)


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
