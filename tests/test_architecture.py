"""The package's shape, checked: layers import only downward, no import cycle
(imports inside functions included), small functions and modules, and every
import inside a function says why it is there (docs/architecture.md)."""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "jaxguide"
# Lower layers first; a module may import its own layer and any layer before it.
LAYERS = ("model", "sim", "study", "analysis", "api", "cli")
MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 600
# Third-party packages the pure model may not use (no files, no tables).
MODEL_FORBIDDEN = ("pandas", "pyarrow", "matplotlib", "pathlib", "json", "os")


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        rel = p.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


# jaxguide.stl (the requirement language) is in the sim layer: the scan streams its
# robustness, and its parser raises sim.errors' InputError.
LAYER_OF = {"stl": "sim"}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    name = LAYER_OF.get(parts[1], parts[1]) if len(parts) > 1 else None
    return name if name in LAYERS else None


def _resolve(module: str, path: pathlib.Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    pkg = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = pkg[: len(pkg) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: pathlib.Path):
    """(imported jaxguide module, line, inside a function) for every import statement."""
    tree = ast.parse(path.read_text())
    inner = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
             for n in ast.walk(f) if isinstance(n, (ast.Import, ast.ImportFrom))}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, path, node)
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for t in targets:
            yield t, node.lineno, id(node) in inner


def _jaxguide_edges():
    for mod, path in MODULES.items():
        for target, line, inner in _imports(mod, path):
            if target.split(".")[0] == "jaxguide" and target in MODULES and target != mod:
                yield mod, target, line, inner


def test_layers_import_only_downward():
    bad = []
    for mod, target, line, _ in _jaxguide_edges():
        lm, lt = _layer(mod), _layer(target)
        if lt is None:          # jaxguide/__init__.py: the version only
            continue
        if lm is None or LAYERS.index(lt) > LAYERS.index(lm):
            bad.append(f"{MODULES[mod].relative_to(ROOT.parent)}:{line} imports {target}")
    assert not bad, "\n".join(bad)


def test_no_import_cycle():
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for mod, target, _, _ in _jaxguide_edges():
        # A package's __init__ is imported with any of its modules; a module
        # importing its own package's __init__ is not a cycle of concepts.
        if not mod.startswith(target + "."):
            graph[mod].add(target)
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycles.append(" -> ".join(stack[stack.index(nxt):] + [nxt]))
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "\n".join(cycles)


def test_inner_imports_say_why():
    """An import inside a function keeps an optional dependency optional or the
    CLI fast; a comment on its line or the line above says which."""
    bad = []
    for mod, path in MODULES.items():
        lines = path.read_text().splitlines()
        for _, line, inner in _imports(mod, path):
            if inner and "#" not in lines[line - 1] and not lines[line - 2].strip().startswith("#"):
                bad.append(f"{path.relative_to(ROOT.parent)}:{line}: {lines[line - 1].strip()}")
    assert not bad, "\n".join(sorted(set(bad)))


def test_model_layer_is_pure():
    bad = []
    for mod, path in MODULES.items():
        if _layer(mod) != "model":
            continue
        for target, line, _ in _imports(mod, path):
            if target.split(".")[0] in MODEL_FORBIDDEN:
                bad.append(f"{path.relative_to(ROOT.parent)}:{line} imports {target}")
    assert not bad, "\n".join(bad)


def test_modules_are_small():
    big = {str(p.relative_to(ROOT.parent)): n for p in MODULES.values()
           if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not big, big


def test_functions_are_small():
    big = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    big.append(f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name} ({n} lines)")
    assert not big, "\n".join(big)


def test_no_reference_outside_repository():
    """Docstrings and comments cite files that ship with the repository."""
    bad = [str(p.relative_to(ROOT.parent)) for p in MODULES.values()
           if any(name in p.read_text() for name in ("ERRATA.md", "DESIGN.md"))]
    assert not bad, bad


def test_the_checker_sees_edges():
    """The checks above are not vacuous: known imports, absolute and relative, are edges."""
    edges = list(_jaxguide_edges())
    assert ("jaxguide.sim.simulate", "jaxguide.model.engagement") in {(m, t) for m, t, _, _ in edges}
