"""The reference docs: every public name has a docstring, docs/api.md is what
scripts/make_docs.py writes, and docs/model_format.md covers every key the loader accepts."""

import importlib.util
import pathlib
import re

import pytest

import newtonjax as nj
from newtonjax import _io, _validate

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"


@pytest.fixture(scope="module")
def make_docs():
    spec = importlib.util.spec_from_file_location("make_docs", ROOT / "scripts" / "make_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_public_name_has_a_docstring(make_docs):
    names = [f"{m.__name__}.{n}" for p in make_docs.PACKAGES for m in make_docs.public_modules(p)
             for n in make_docs.public_names(m)]
    assert len(names) > 100  # the three packages and their public submodules were found
    assert "controllers.walking.WalkParams" in names and "tuning.metrics.gait_metrics" in names
    missing = make_docs.missing_docstrings()
    assert not missing, f"public names without a docstring: {', '.join(missing)}"


def test_missing_docstring_is_detected(make_docs):
    import dataclasses

    @dataclasses.dataclass
    class Bare:  # dataclasses writes "Bare(x: int)" as its __doc__: not a docstring
        x: int

    def bare():
        pass

    assert make_docs.own_docstring(Bare) is None
    assert make_docs.own_docstring(bare) is None
    assert make_docs.own_docstring(nj.load_model).startswith("Load and build a model")


def test_api_md_is_up_to_date(make_docs):
    current = (DOCS / "api.md").read_text()
    assert current == make_docs.render(), "docs/api.md is out of date: run .venv/bin/python scripts/make_docs.py"


def test_api_md_documents_every_public_name(make_docs):
    text = (DOCS / "api.md").read_text()
    for package in make_docs.PACKAGES:
        for module in make_docs.public_modules(package):
            for name in make_docs.public_names(module):
                assert f"`{module.__name__}.{name}`" in text, f"{module.__name__}.{name}"


def _schema_keys():
    keys = set(_io._TOP_KEYS) | set(_io._BODY_KEYS) | set(_io._JOINT_KEYS) | set(_io._SPRING_KEYS)
    for allowed in _io._TERRAIN_KEYS.values():
        keys |= set(allowed)
    for allowed in _validate.SHAPE_FIELDS.values():
        keys |= set(allowed)
    return keys


def test_model_format_names_every_key_the_loader_accepts():
    text = (DOCS / "model_format.md").read_text()
    documented = set(re.findall(r"`([a-z_]+)`", text))
    keys = _schema_keys()
    assert len(keys) > 40
    missing = sorted(keys - documented)
    assert not missing, f"docs/model_format.md does not document: {', '.join(missing)}"
    kinds = {"plane", "box", "stairs", "sphere", "capsule", "cylinder", "mesh", "spherical", "revolute",
             "universal", "prismatic", "fixed"}
    assert not kinds - documented


def test_model_format_example_loads():
    text = (DOCS / "model_format.md").read_text()
    example = re.search(r"## Example\s+```toml\n(.*?)```", text, re.DOTALL).group(1)
    spec = nj.loads_model_spec(example, source="<docs example>")
    model = nj.build_model(spec)
    assert model.n_bodies == 2 and model.n_joints == 2 and model.n_contacts > 0


def test_notebooks_match_their_sources_and_carry_no_outputs():
    import nbformat

    spec = importlib.util.spec_from_file_location("nb_build", ROOT / "notebooks" / "build.py")
    build = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build)
    sources = build.sources()
    stems = [s.stem for s in sources]
    assert stems == ["01_quickstart", "02_control_algorithms", "03_biped_walk", "04_differentiable_rollouts",
                     "05_tuning", "06_stairs"]
    for src in sources:
        path = ROOT / "notebooks" / f"{src.stem}.ipynb"
        assert path.read_text() == build.text_of(src), f"{path.name} is stale: run .venv/bin/python notebooks/build.py"
        nb = nbformat.read(path, as_version=4)
        nbformat.validate(nb)
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and all(not c.outputs and c.execution_count is None for c in code), path.name
        # Each runs short by default and reads the flag for the full version.
        assert "NEWTONJAX_NB_FULL" in "".join(c.source for c in code), path.name


def test_readme_pictures_and_local_links_exist():
    """Every picture and relative link of the README names a committed file."""
    text = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)#\s]+)\)", text)
    local = [t for t in targets if "://" not in t]
    assert any(t.endswith(".png") for t in local)  # the walking biped, the tuning curve
    missing = [t for t in local if not (ROOT / t).exists()]
    assert not missing, f"README links to missing files: {missing}"
