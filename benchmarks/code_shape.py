"""Shape of the package in numbers: modules, longest function, biggest module, imports inside functions.

    python benchmarks/code_shape.py jaxguide
    python benchmarks/code_shape.py --report-code REV      # e.g. 6e127ec, HEAD, or WORKTREE

The figures the refactor issue asks for (before/after: run it on a worktree of the old revision).

``--report-code REV`` counts the lines of the report pipeline at any commit (or of the
working tree with ``WORKTREE``), per file and in total, read with ``git show REV:PATH``.
The accounting: every file whose job is the safety report, whatever its name at that commit.

* At 6e127ec (before the layering) that is jaxguide/report.py (which then also held the run
  loading, the per-cell aggregation, the re-simulation, the steady-state verdict and the
  document model), report_plots.py and cmd_report.py: 2108 lines.
* Since then: jaxguide/analysis/report*.py, templates/*, cli/report.py, and the modules that
  took over the old report.py's jobs: document.py (the document model), cells.py (the
  per-cell aggregation; counted whole although the API and notebooks use it too),
  resimulate.py (re-simulation), steady_state.py, distribution_plots.py (the distribution
  figures of the old report_plots.py).  rundir.py is not counted: the sweep's run-directory
  reader/writer, of which the old report.py held only load_run (35 lines).
* "sections added since 6e127ec" (report_map.py: the safe-region map, report_sensitivity.py:
  "What drives failures") are counted in the total and also shown separately.
"""
import ast, fnmatch, pathlib, subprocess, sys

REPORT_CODE = ("jaxguide/report.py", "jaxguide/report_plots.py", "jaxguide/cmd_report.py",
               "jaxguide/analysis/report*.py", "jaxguide/analysis/templates/*",
               "jaxguide/analysis/document.py", "jaxguide/analysis/cells.py",
               "jaxguide/analysis/resimulate.py", "jaxguide/analysis/steady_state.py",
               "jaxguide/analysis/distribution_plots.py", "jaxguide/cli/report.py")
ADDED_SINCE = ("jaxguide/analysis/report_map.py", "jaxguide/analysis/report_sensitivity.py")


def report_code(rev: str) -> None:
    """Print the report pipeline's line count at rev, per file, and the totals."""
    git = lambda *a: subprocess.run(("git", *a), capture_output=True, text=True, check=True).stdout  # noqa: E731
    if rev == "WORKTREE":
        names = git("ls-files", "--cached", "--others", "--exclude-standard", "jaxguide").split()
        read = lambda n: pathlib.Path(n).read_text()  # noqa: E731
    else:
        names = git("ls-tree", "-r", "--name-only", rev, "jaxguide").split()
        read = lambda n: git("show", f"{rev}:{n}")  # noqa: E731
    files = sorted(n for n in names if any(fnmatch.fnmatch(n, p) for p in REPORT_CODE)
                   and pathlib.Path(n).suffix != ".pyc")
    sizes = {n: len(read(n).splitlines()) for n in files}
    for n, k in sizes.items():
        print(f"{k:6d}  {n}")
    added = sum(k for n, k in sizes.items() if n in ADDED_SINCE)
    print(f"report code at {rev}: {sum(sizes.values())} lines in {len(sizes)} files "
          f"({sum(sizes.values()) - added} without the sections added since 6e127ec)")


if len(sys.argv) == 3 and sys.argv[1] == "--report-code":
    report_code(sys.argv[2])
    sys.exit(0)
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
