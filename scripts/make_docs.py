"""Write `docs/api.md`, the reference of the public API, from the docstrings.

The public API is every public name (the module's `__all__`, or else every name that does
not start with `_` and is defined in the package) of `newtonjax`, `controllers` and
`tuning` and of their public submodules (`controllers.walking`, `tuning.metrics`, ...).

```bash
.venv/bin/python scripts/make_docs.py           # (re)write docs/api.md
.venv/bin/python scripts/make_docs.py --check   # exit 1 if docs/api.md is out of date
```

`tests/test_docs.py` runs the check, and checks that every public name has a docstring.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import pathlib
import pkgutil
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("newtonjax", "controllers", "tuning")
API_MD = ROOT / "docs" / "api.md"
_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_MAX_REPR = 100


def public_modules(package: str) -> list:
    """The package and its public submodules (no leading `_` anywhere in the name), in
    name order after the package itself."""
    pkg = importlib.import_module(package)
    mods = [pkg]
    if hasattr(pkg, "__path__"):
        for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
            if not info.name.startswith("_"):
                mods.extend(public_modules(f"{package}.{info.name}"))
    return mods


def _defined_in(obj, package: str) -> bool:
    mod = getattr(obj, "__module__", None)
    return isinstance(mod, str) and (mod == package or mod.startswith(package + "."))


def public_names(module) -> list[str]:
    """A module's public names, sorted: its `__all__`, or else the names without a leading
    `_` that are not modules and whose objects (classes, functions) the package defines
    (imports such as `jnp` or `Path` are left out)."""
    package = module.__name__.split(".")[0]
    if hasattr(module, "__all__"):
        return sorted(set(module.__all__))
    out = []
    for name, obj in vars(module).items():
        if name.startswith("_") or inspect.ismodule(obj):
            continue
        if (inspect.isclass(obj) or inspect.isroutine(obj)) and not _defined_in(obj, package):
            continue
        if not (inspect.isclass(obj) or inspect.isroutine(obj)) and name not in _annotated_constants(module):
            continue
        out.append(name)
    return sorted(out)


def _annotated_constants(module) -> set[str]:
    """Upper-case module constants assigned in the module's own source (`NAME = ...`)."""
    try:
        source = inspect.getsource(module)
    except (OSError, TypeError):
        return set()
    return set(re.findall(r"^([A-Z][A-Z0-9_]*)\s*(?::[^=]+)?=", source, re.MULTILINE))


def own_docstring(obj) -> str | None:
    """The docstring written for `obj` itself: None for a function without one, a class
    whose only docstring is the one `dataclasses` generates (`Name(field: type, ...)`) or
    one inherited from a base, and for constants (instances carry their class's)."""
    if inspect.isclass(obj):
        doc = obj.__dict__.get("__doc__")
        if not doc or doc.startswith(f"{obj.__name__}("):
            return None
        return inspect.cleandoc(doc)
    if inspect.isroutine(obj) or isinstance(obj, property):
        doc = getattr(obj, "__doc__", None)
        return inspect.cleandoc(doc) if doc else None
    return None


def constant_comment(module, name: str) -> str | None:
    """The `#` comment just above `NAME = ...` (or at the end of its line) in the module's
    source: how constants are documented here."""
    try:
        lines = inspect.getsource(module).splitlines()
    except (OSError, TypeError):
        return None
    pattern = re.compile(rf"^{re.escape(name)}\s*(?::[^=]+)?=")
    for i, line in enumerate(lines):
        if pattern.match(line):
            above = []
            j = i - 1
            while j >= 0 and lines[j].lstrip().startswith("#"):
                above.insert(0, lines[j].lstrip()[1:].strip())
                j -= 1
            if above:
                return " ".join(above)
            trailing = line.split("#", 1)[1].strip() if "#" in line else ""
            return trailing or None
    return None


def missing_docstrings() -> list[str]:
    """`module.name` of every public class or function without a docstring of its own."""
    out = []
    for package in PACKAGES:
        for module in public_modules(package):
            for name in public_names(module):
                obj = getattr(module, name)
                if (inspect.isclass(obj) or inspect.isroutine(obj)) and own_docstring(obj) is None:
                    out.append(f"{module.__name__}.{name}")
    return out


class _Annotation(str):
    """A string annotation (`from __future__ import annotations`) shown without quotes."""

    def __repr__(self):
        return str(self)


def _signature(obj) -> str:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return "(...)"
    def plain(a):
        return _Annotation(a) if isinstance(a, str) else a
    params = [p.replace(annotation=plain(p.annotation)) for p in sig.parameters.values()]
    sig = sig.replace(parameters=params, return_annotation=plain(sig.return_annotation))
    return _ADDRESS.sub("", str(sig))


def _short_repr(value) -> str:
    text = _ADDRESS.sub("", repr(value))
    return text if len(text) <= _MAX_REPR else text[: _MAX_REPR - 3] + "..."


def _members(cls) -> list[tuple[str, object]]:
    """Public methods and properties a class defines itself, sorted by name."""
    out = []
    for name, value in sorted(vars(cls).items()):
        if name.startswith("_"):
            continue
        if isinstance(value, (staticmethod, classmethod)):
            value = value.__func__
        if inspect.isfunction(value) or isinstance(value, property):
            out.append((name, value))
    return out


def _entry(module, name: str) -> list[str]:
    obj = getattr(module, name)
    qual = f"{module.__name__}.{name}"
    lines = []
    if inspect.isclass(obj):
        bases = [b for b in obj.__bases__ if b is not object]
        base = f"({', '.join(b.__name__ for b in bases)})" if bases else ""
        lines += [f"### class `{qual}`{' ' + base if base else ''}", "", "```python",
                  f"{name}{_signature(obj)}", "```", ""]
        lines += [own_docstring(obj) or "*(no docstring)*", ""]
        members = _members(obj)
        if members:
            lines += ["Members:", ""]
            for mname, member in members:
                if isinstance(member, property):
                    head = f"- `{mname}` (property)"
                else:
                    head = f"- `{mname}{_signature(member)}`"
                doc = own_docstring(member)
                if doc:
                    first, *rest = doc.splitlines()
                    lines.append(f"{head}: {first}")
                    lines += [f"  {r}" if r.strip() else "" for r in rest]
                else:
                    lines.append(head)
            lines.append("")
    elif inspect.isroutine(obj):
        lines += [f"### `{qual}`", "", "```python", f"{name}{_signature(obj)}", "```", ""]
        lines += [own_docstring(obj) or "*(no docstring)*", ""]
    else:
        lines += [f"### `{qual}`", "", f"`{type(obj).__name__}`: `{_short_repr(obj)}`", ""]
        comment = constant_comment(module, name)
        if comment:
            lines += [comment, ""]
    return lines


def render() -> str:
    """The text of `docs/api.md`."""
    out = ["# API reference", "",
           ("Generated from the docstrings by `scripts/make_docs.py`; do not edit by hand "
            "(`tests/test_docs.py` checks that it is up to date)."), "",
           "The model-file schema is in [model_format.md](model_format.md).", "", "## Contents", ""]
    sections = []
    for package in PACKAGES:
        for module in public_modules(package):
            names = public_names(module)
            if not names:
                continue
            anchor = module.__name__.replace(".", "")
            out.append(f"- [`{module.__name__}`](#{anchor}) ({len(names)} names)")
            body = [f"## {module.__name__}", ""]
            doc = inspect.getdoc(module)
            if doc:
                body += [doc, ""]
            for name in names:
                body += _entry(module, name)
            sections.append(body)
    out.append("")
    for body in sections:
        out += body
    text = "\n".join(out)
    return re.sub(r"\n{3,}", "\n\n", text).rstrip() + "\n"


def main(argv=None) -> int:
    """Write docs/api.md, or with `--check` report whether it is up to date."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/api.md differs from the docstrings")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = API_MD.read_text() if API_MD.exists() else ""
        if current != text:
            print(f"{API_MD.relative_to(ROOT)} is out of date: run .venv/bin/python scripts/make_docs.py")
            return 1
        print(f"{API_MD.relative_to(ROOT)} is up to date")
        return 0
    API_MD.parent.mkdir(parents=True, exist_ok=True)
    API_MD.write_text(text)
    missing = missing_docstrings()
    print(f"wrote {API_MD.relative_to(ROOT)}" + (f"; no docstring: {', '.join(missing)}" if missing else ""))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
