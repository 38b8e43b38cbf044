"""The package's architecture: folder order is dependency order, and there are no import cycles.

Parses every module's imports (module level and inside functions) and checks:

- each module imports only from its own layer or those below it (:data:`LAYERS`, lowest first; layers
  on one line are peers and do not import each other);
- no import cycle between modules;
- no function-level import of another module of the package (a deferred import hides a cycle);
- a function-level import of a third-party package says why on its line (a comment: heavy or optional).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "rcm_cosim"

#: Layers, lowest first; a tuple holds peers.
LAYERS = (
    ("errors",),
    ("model",),
    ("laws",),
    ("cosim",),
    ("plants",),
    ("native",),
    ("blocks",),
    ("scenario",),
    ("app",),
    ("stability", "exchange"),
    ("reporting",),
    ("studies",),
    ("cli",),
)
RANK = {name: (rank, name) for rank, names in enumerate(LAYERS) for name in names}


def _modules() -> dict[str, Path]:
    mods = {}
    for path in PACKAGE.rglob("*.py"):
        if "sources" in path.relative_to(PACKAGE).parts:
            continue
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _imports(name: str, path: Path):
    """(target module or None for third-party, line, function-level, line text) of each import."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    lines = path.read_text(encoding="utf-8").splitlines()
    is_pkg = path.name == "__init__.py"
    nested = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            nested.update(id(n) for n in ast.walk(fn) if n is not fn)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [f"{mod}.{a.name}" for a in node.names] if mod.startswith("rcm_cosim") else [mod]
        else:
            continue
        for t in targets:
            if not t.startswith("rcm_cosim"):
                yield None, node.lineno, id(node) in nested, lines[node.lineno - 1]
                continue
            while t not in MODULES and "." in t:
                t = t.rpartition(".")[0]
            if t != name:
                yield t, node.lineno, id(node) in nested, lines[node.lineno - 1]


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _graph() -> dict[str, set[str]]:
    graph = {m: set() for m in MODULES}
    for m, path in MODULES.items():
        for target, *_ in _imports(m, path):
            # a package and its own sub-modules (re-exports) are one unit, not a cycle
            if target and not (target.startswith(m + ".") or m.startswith(target + ".")):
                graph[m].add(target)
    return graph


def test_every_module_belongs_to_a_layer():
    unknown = sorted(m for m in MODULES if _layer(m) is not None and _layer(m) not in RANK)
    assert not unknown, f"modules outside the layers of {__file__}: {unknown} (add their folder to LAYERS)"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_downwards(module):
    own = _layer(module)
    bad = []
    for target, line, _, _ in _imports(module, MODULES[module]):
        other = _layer(target) if target else None
        if own is None or other is None or other == own:
            continue
        if RANK[other][0] >= RANK[own][0]:
            bad.append(f"line {line}: {target} ({other} is not below {own})")
    assert not bad, f"{module} imports upwards or sideways: " + "; ".join(bad)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_function_level_imports_are_deferred_dependencies_only(module):
    bad = []
    for target, line, nested, text in _imports(module, MODULES[module]):
        if not nested:
            continue
        if target is not None:
            bad.append(f"line {line}: {target} (import the package's own modules at module level)")
        elif "#" not in text:
            bad.append(f"line {line}: {text.strip()!r} (say on the line why it is deferred)")
    assert not bad, f"{module}: " + "; ".join(bad)


def test_no_import_cycles():
    graph = _graph()
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v, counter=[0]):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)
