import jax

jax.config.update("jax_enable_x64", True)


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: takes over a minute (a long rollout or its own compile); -m 'not slow' skips it")
