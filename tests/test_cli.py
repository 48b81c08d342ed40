"""`newtonjax simulate` end to end, and its errors."""

import subprocess
import sys

import numpy as np
import pytest

from newtonjax_cli import main

REQUIRED = ("t", "body_names", "body_mass", "pos", "quat", "vel", "omega", "energy", "constraint_error")


def test_simulate_writes_npz_and_plot(tmp_path, capsys):
    out, png = tmp_path / "dp.npz", tmp_path / "dp.png"
    rc = main(["simulate", "double_pendulum", "--seconds", "0.5", "--dt", "0.001", "--out", str(out), "--plot", str(png)])
    assert rc == 0
    data = np.load(out)
    for key in REQUIRED:
        assert key in data, key
    T, N = 501, 2
    assert data["t"].shape == (T,)
    assert data["pos"].shape == (T, N, 3) and data["quat"].shape == (T, N, 4)
    assert data["vel"].shape == (T, N, 3) and data["omega"].shape == (T, N, 3)
    assert data["energy"].shape == (T,) and data["constraint_error"].shape == (T,)
    assert list(data["body_names"]) == ["upper", "lower"]
    np.testing.assert_allclose(data["body_mass"], [1.0, 1.0])
    np.testing.assert_allclose(np.linalg.norm(data["quat"], axis=-1), 1.0, atol=1e-12)
    assert data["pos"][-1, 1, 2] < -0.5  # the lower link swung down
    assert png.stat().st_size > 10_000
    text = capsys.readouterr().out
    for word in ("bodies", "joints", "unknowns", "equations active", "steps", "events", "max solver residual", "wall time"):
        assert word in text


def test_simulate_rk4_from_a_model_file(tmp_path):
    model = tmp_path / "p.toml"
    model.write_text(
        'name = "p"\n[[bodies]]\nname = "rod"\nmass = 1.0\ninertia = [0.084, 0.084, 0.0004]\n'
        'position = [0.0, 0.0, -0.5]\n[[joints]]\nname = "pin"\nkind = "revolute"\nparent = "world"\n'
        'child = "rod"\nanchor = [0.0, 0.0, 0.0]\naxis = [0.0, 1.0, 0.0]\n'
    )
    out = tmp_path / "p.npz"
    assert main(["simulate", str(model), "--seconds", "0.2", "--integrator", "rk4", "--out", str(out)]) == 0
    data = np.load(out)
    # Hanging at rest: it stays there.
    np.testing.assert_allclose(data["pos"][-1, 0], [0, 0, -0.5], atol=1e-9)


def test_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "x.npz"
    out.write_bytes(b"keep me")
    rc = main(["simulate", "pendulum", "--seconds", "0.01", "--out", str(out)])
    assert rc == 2
    assert out.read_bytes() == b"keep me"
    assert "--force" in capsys.readouterr().err
    assert main(["simulate", "pendulum", "--seconds", "0.01", "--out", str(out), "--force"]) == 0
    assert "t" in np.load(out)


@pytest.mark.parametrize(
    "text,needle",
    [
        ('name = "x"\n[[bodies]\n', "line"),
        ('name = "x"\n[[bodies]]\nname = "a"\nmas = 1.0\ninertia = [1.0, 1.0, 1.0]\nposition = [0, 0, 0]\n', "did you mean"),
        ('name = "x"\n[[bodies]]\nname = "a"\nmass = -1.0\ninertia = [1.0, 1.0, 1.0]\nposition = [0, 0, 0]\n', "mass"),
    ],
)
def test_bad_model_file_is_one_clear_line_without_traceback(tmp_path, text, needle):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "newtonjax_cli", "simulate", str(bad), "--seconds", "0.1", "--out", str(tmp_path / "o.npz")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "bad.toml" in proc.stderr and needle in proc.stderr
    assert not (tmp_path / "o.npz").exists()


def test_unknown_example_lists_the_examples(capsys):
    assert main(["simulate", "no_such_model", "--seconds", "0.1", "--out", "/tmp/never.npz"]) == 2
    err = capsys.readouterr().err
    assert "no_such_model" in err


def test_examples_command_lists_bundled_models(capsys):
    assert main(["examples"]) == 0
    out = capsys.readouterr().out
    for name in ("pendulum", "double_pendulum", "spinning_box", "four_bar", "chain5", "tree9"):
        assert name in out


def test_simulate_contact_model_writes_forces_modes_and_events(tmp_path):
    out = tmp_path / "ball.npz"
    assert main(["simulate", "bouncing_ball", "--seconds", "1.0", "--out", str(out), "--plot", str(tmp_path / "b.png")]) == 0
    d = np.load(out)
    T = 1001
    assert d["contact_force"].shape == (T, 1, 3)
    assert d["contact_mode"].shape == (T, 1)
    ev = d["events"]
    assert ev.dtype.names == ("time", "kind", "body", "other", "slot")
    assert ev["kind"][0] == "touchdown" and ev["body"][0] == "ball" and ev["other"][0] == "terrain"
    assert abs(ev["time"][0] - np.sqrt(2 / 9.81)) < 1e-9
    assert (tmp_path / "b.png").stat().st_size > 10_000


# --- the persistent compilation cache -------------------------------------------------------

_CACHE_SCRIPT = """
import sys, time
import jax, jax.numpy as jnp
import newtonjax as nj
folder = nj.enable_compile_cache(sys.argv[1], min_compile_seconds=0.0)
assert folder is not None and str(folder) == sys.argv[1], folder
assert jax.config.jax_compilation_cache_dir == sys.argv[1]
assert jax.config.jax_compilation_cache_max_size == 2 * 2**30  # bounded, least recently used evicted
def f(x):
    for k in range(40):  # enough work for XLA to have something to store
        x = jnp.sin(x) * (k + 1.0) + jnp.cos(x @ x.T) @ x
    return x
print(float(jax.jit(f)(jnp.eye(8)).sum()))
"""


def _cache_run(env, folder):
    proc = subprocess.run([sys.executable, "-c", _CACHE_SCRIPT, str(folder)], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def _env(**extra):
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith("NEWTONJAX_")}
    return env | extra


def test_compile_cache_stores_executables_and_a_rerun_gets_the_same_result(tmp_path):
    folder = tmp_path / "cache"
    first = _cache_run(_env(), folder)
    entries = sorted(p.name for p in folder.iterdir())
    assert entries, "the first run stored nothing"
    second = _cache_run(_env(), folder)
    assert second == first
    assert sorted(p.name for p in folder.iterdir()) == entries  # a hit: nothing new was stored


def test_compile_cache_stores_beside_an_entry_without_access_time(tmp_path):
    # An entry written without a size limit (or by a run killed mid-write) has no KEY-atime
    # file; JAX's eviction then fails every later store (jax-ml/jax#39880) unless it is dated.
    folder = tmp_path / "cache"
    folder.mkdir()
    orphan = folder / ("jit_old-" + "0" * 64 + "-cache")
    orphan.write_bytes(b"an executable stored without a size limit")
    proc = subprocess.run([sys.executable, "-c", _CACHE_SCRIPT, str(folder)], capture_output=True, text=True,
                          env=_env())
    assert proc.returncode == 0, proc.stderr
    assert "Error writing persistent compilation cache" not in proc.stderr, proc.stderr
    stored = {p.name for p in folder.iterdir()} - {orphan.name, ".lockfile"}
    assert any(n.endswith("-cache") for n in stored), stored  # the new program was stored
    assert orphan.with_name(orphan.name.replace("-cache", "-atime")).exists()


def test_compile_cache_switch_off_by_environment(tmp_path):
    folder = tmp_path / "cache"
    script = "import sys, newtonjax as nj; print(nj.enable_compile_cache(sys.argv[1]))"
    proc = subprocess.run([sys.executable, "-c", script, str(folder)], capture_output=True, text=True,
                          env=_env(NEWTONJAX_COMPILE_CACHE="0"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "None"
    assert not folder.exists()


@pytest.mark.parametrize("flag", [False, True])
def test_cli_keeps_compiles_in_the_cache_folder_unless_told_not_to(tmp_path, flag):
    folder = tmp_path / "cache"
    out = tmp_path / "tree.npz"
    # The 9-body tree compiles in a few seconds: longer than the 1 s JAX needs to store it.
    cmd = [sys.executable, "-m", "newtonjax_cli", *(["--no-compile-cache"] if flag else []),
           "simulate", "tree9", "--seconds", "0.01", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(NEWTONJAX_CACHE_DIR=str(folder)))
    assert proc.returncode == 0, proc.stderr
    assert out.exists()
    stored = list(folder.iterdir()) if folder.exists() else []
    assert (len(stored) == 0) if flag else (len(stored) > 0)


def test_cache_command_reports_and_clears_the_folder(tmp_path):
    folder = tmp_path / "cache"
    folder.mkdir()
    (folder / "a-cache").write_bytes(b"x" * 3000)
    (folder / "b-cache").write_bytes(b"y" * 1000)
    env = _env(NEWTONJAX_CACHE_DIR=str(folder))
    run = lambda *a: subprocess.run([sys.executable, "-m", "newtonjax_cli", "cache", *a],  # noqa: E731
                                    capture_output=True, text=True, env=env)
    info = run()
    assert info.returncode == 0, info.stderr
    assert str(folder) in info.stdout and "entries   2" in info.stdout and "state     on" in info.stdout
    cleared = run("clear")
    assert cleared.returncode == 0 and "removed 2 entries" in cleared.stdout
    assert not folder.exists()
    assert "entries   0" in run("info").stdout
