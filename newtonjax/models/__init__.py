"""Example model files shipped with newtonjax (package data: `newtonjax/models/*.toml`)."""

from __future__ import annotations

import importlib.resources
import pathlib


def list_examples() -> list[str]:
    """Names of the example models.

    **Returns:** sorted names such as `"double_pendulum"`, each usable with `example_path`.
    """
    folder = importlib.resources.files(__name__)
    return sorted(item.name[: -len(".toml")] for item in folder.iterdir()
                  if item.name.endswith(".toml"))


def example_path(name: str) -> pathlib.Path:
    """Path of an example model file.

    **Arguments:**

    - `name`: the example's name, with or without `.toml` (see `list_examples`).

    **Returns:** the `pathlib.Path` of the file. Raises `ValueError` listing the examples
    when there is none of that name.
    """
    stem = name[: -len(".toml")] if name.endswith(".toml") else name
    if stem not in list_examples():
        raise ValueError(f"no example model '{name}'; the examples are: "
                         f"{', '.join(list_examples())}")
    # The package is installed as plain files (not zipped), so the resource is a real path.
    return pathlib.Path(str(importlib.resources.files(__name__) / f"{stem}.toml"))
