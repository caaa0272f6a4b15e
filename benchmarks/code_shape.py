"""Shape of the package in numbers: modules, longest function, biggest module, imports inside functions.

    python benchmarks/code_shape.py jaxguide

The figures the refactor issue asks for (before/after: run it on a worktree of the old revision).
"""
import ast, pathlib, sys
root = pathlib.Path(sys.argv[1])
mods = sorted(p for p in root.rglob('*.py'))
longest = max(((n.end_lineno-n.lineno+1, f"{p.relative_to(root.parent)}:{n.name}") for p in mods for n in ast.walk(ast.parse(p.read_text())) if isinstance(n,(ast.FunctionDef,ast.AsyncFunctionDef))))
biggest = max((len(p.read_text().splitlines()), str(p.relative_to(root.parent))) for p in mods)
inner = 0
for p in mods:
    t = ast.parse(p.read_text())
    for f in ast.walk(t):
        if isinstance(f,(ast.FunctionDef,ast.AsyncFunctionDef)):
            for n in f.body:
                for m in ast.walk(n):
                    if isinstance(m,(ast.Import,ast.ImportFrom)): inner += 1
print(f"modules {len(mods)}  longest function {longest}  biggest module {biggest}  imports inside functions {inner}")
