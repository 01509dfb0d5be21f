"""Import rules of the project, by an AST scan of engine/ and service/:

- the engine imports nothing from the service (it is usable, and tested, alone);
- no module imports another module's ``_private`` name (or a name from a
  ``_private`` module of another package): what is shared gets a public name in
  the module that owns it.
"""

from __future__ import annotations

import ast
import os

from tests.server import ROOT

PACKAGES = ("engine", "service")
#: Private imports that are someone else's to remove (module, imported name): none left.
KNOWN: set = set()


def _modules():
    for pkg in PACKAGES:
        for dirpath, dirnames, filenames in os.walk(os.path.join(ROOT, pkg)):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            for name in sorted(filenames):
                if name.endswith(".py"):
                    path = os.path.join(dirpath, name)
                    rel = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
                    is_pkg = rel.endswith(".__init__")
                    yield (rel[: -len(".__init__")] if is_pkg else rel), is_pkg, path


def _imports(module: str, is_pkg: bool, path: str):
    """(imported module, imported name or None) of every import in the file, relative ones resolved."""
    tree = ast.parse(open(path, encoding="utf-8").read(), path)
    package = module if is_pkg else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                yield target, alias.name


def _is_private(part: str) -> bool:
    return part.startswith("_") and not (part.startswith("__") and part.endswith("__"))


def test_engine_imports_nothing_from_service():
    bad = [(m, t) for m, is_pkg, p in _modules() if m.split(".")[0] == "engine"
           for t, _ in _imports(m, is_pkg, p) if t.split(".")[0] == "service"]
    assert bad == []


def test_no_module_imports_another_modules_private_names():
    modules = {m for m, _, _ in _modules()}
    bad = set()
    for module, is_pkg, path in _modules():
        for target, name in _imports(module, is_pkg, path):
            if target.split(".")[0] not in PACKAGES:
                continue
            if name and f"{target}.{name}" in modules:  # "from package import module": a module import
                target, name = f"{target}.{name}", None
            parts = target.split(".")
            for i, part in enumerate(parts):
                owner = ".".join(parts[:i])  # a private module is its package's own
                if _is_private(part) and module != owner and not module.startswith(owner + "."):
                    bad.add((module, target))
            if name and _is_private(name):
                bad.add((module, f"{target}.{name}"))
    assert sorted(bad - KNOWN) == []
