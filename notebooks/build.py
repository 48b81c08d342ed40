"""Build the notebooks (`notebooks/*.ipynb`) from their sources (`notebooks/src/*.py`).

A source is a plain Python script in the "percent" format: `# %%` starts a code cell,
`# %% [markdown]` a markdown cell whose lines are `# `-prefixed comments. The notebooks
are written without outputs (nothing stale is committed); `scripts/notebooks.sh` builds
and executes them, and `tests/test_docs.py` checks that they match their sources.

```bash
.venv/bin/python notebooks/build.py            # write notebooks/*.ipynb
.venv/bin/python notebooks/build.py --check    # exit 1 if one differs from its source
.venv/bin/python notebooks/build.py --execute out/notebooks   # executed copies, with outputs
```
"""

from __future__ import annotations

import argparse
import pathlib
import re
import sys

import nbformat

HERE = pathlib.Path(__file__).resolve().parent
SOURCES = HERE / "src"
_CELL = re.compile(r"^# %%(?:\s*\[(\w+)\])?\s*$")
KERNELSPEC = {"display_name": "Python 3", "language": "python", "name": "python3"}


def parse(text: str) -> list[tuple[str, str]]:
    """`(kind, source)` cells of a percent-format script (`kind` "code" or "markdown");
    text before the first `# %%` is dropped, as are empty cells."""
    cells, kind, lines = [], None, []

    def flush():
        if kind is None:
            return
        body = "\n".join(lines).strip("\n")
        if kind == "markdown":
            body = "\n".join(re.sub(r"^# ?", "", ln) for ln in body.splitlines())
        if body.strip():
            cells.append((kind, body))

    for line in text.splitlines():
        m = _CELL.match(line)
        if m:
            flush()
            kind, lines = ("markdown" if m.group(1) == "markdown" else "code"), []
        else:
            lines.append(line)
    flush()
    return cells


def notebook(source: pathlib.Path) -> nbformat.NotebookNode:
    """The notebook (no outputs) of one source file."""
    nb = nbformat.v4.new_notebook()
    for i, (kind, body) in enumerate(parse(source.read_text())):
        cell = nbformat.v4.new_markdown_cell(body) if kind == "markdown" else nbformat.v4.new_code_cell(body)
        cell["id"] = f"{source.stem.split('_')[0]}-{i:02d}"  # stable ids: rebuilding changes nothing
        nb.cells.append(cell)
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def text_of(source: pathlib.Path) -> str:
    """The `.ipynb` text of one source."""
    return nbformat.writes(notebook(source)) + "\n"


def sources() -> list[pathlib.Path]:
    """The notebook sources, in order."""
    return sorted(SOURCES.glob("[0-9][0-9]_*.py"))


def execute(target_dir: pathlib.Path, paths=(), timeout: int = 1800) -> list[pathlib.Path]:
    """Run notebooks (default: all) top to bottom in `target_dir` (their working folder)
    and write the executed copies, with outputs, there; the committed ones stay stripped.
    A failing cell raises `nbclient.exceptions.CellExecutionError`."""
    import time

    from nbclient import NotebookClient

    target_dir.mkdir(parents=True, exist_ok=True)
    chosen = [pathlib.Path(p) for p in paths if not pathlib.Path(p).is_dir()] or \
        [HERE / f"{s.stem}.ipynb" for s in sources()]
    written = []
    for path in chosen:
        nb = nbformat.read(path, as_version=4)
        t0 = time.perf_counter()
        NotebookClient(nb, timeout=timeout, kernel_name=KERNELSPEC["name"],
                       resources={"metadata": {"path": str(HERE)}}).execute()
        out = target_dir / path.name
        nbformat.write(nb, out)
        written.append(out)
        print(f"executed {path.name} in {time.perf_counter() - t0:.1f} s -> {out}")
    return written


def main(argv=None) -> int:
    """Write the notebooks, or with `--check` report those that differ from their sources,
    or with `--execute DIR` run them and keep the executed copies in DIR."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if a notebook differs from its source")
    parser.add_argument("--execute", metavar="DIR", help="execute the notebooks, writing executed copies into DIR")
    parser.add_argument("paths", nargs="*", help="with --execute: the notebooks to run (default all)")
    args = parser.parse_args(argv)
    if args.execute:
        execute(pathlib.Path(args.execute), args.paths)
        return 0
    stale = []
    for src in sources():
        target = HERE / f"{src.stem}.ipynb"
        text = text_of(src)
        if args.check:
            if not target.exists() or target.read_text() != text:
                stale.append(target.name)
        else:
            target.write_text(text)
            print(f"wrote {target.relative_to(HERE.parent)}")
    if args.check:
        if stale:
            print(f"out of date: {', '.join(stale)}; run .venv/bin/python notebooks/build.py")
            return 1
        print("notebooks match their sources")
    return 0


if __name__ == "__main__":
    sys.exit(main())
