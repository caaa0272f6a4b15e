"""Argument errors are fast: a bad value or name exits 2 with one line naming the option and
its allowed range or names, in under a second, without importing JAX."""

from __future__ import annotations

import ast
import subprocess
import sys
import time

import pytest

from jaxguide.model import names

# Runs one command in a fresh interpreter; prints whether JAX was imported, the exit status.
PROBE = ("import sys\nfrom jaxguide import cli\n"
         "try:\n    rc = cli.main(sys.argv[1:])\nexcept SystemExit as e:\n    rc = e.code\n"
         "print('JAX' if 'jax' in sys.modules else 'nojax', rc)")

CASES = [
    ("simulate --scenario ST --out {o} --dt -1", "--dt", "> 0 s"),
    ("simulate --scenario ST --out {o} --tf 0.001", "--tf", "--tf >= --dt"),
    ("simulate --scenario ST --out {o} --phi -1", "--phi", ">= 0 m/s"),
    ("simulate --scenario ST --out {o} --guidance-dt 0.015", "--guidance-dt", "k * dt"),
    ("reproduce --out {o} --dt 0", "--dt", "> 0 s"),
    ("sweep {study} --out {o} --chunk 0", "--chunk", ">= 1"),
    ("sweep {study} --out {o} --samples -5", "--samples", ">= 1"),
    ("sweep {bad} --out {o}", "study", "not valid TOML"),
    ("sweep {tmp}/missing.toml --out {o}", "STUDY", "an existing file"),
    ("rerun {tmp}/missing --id 0 --out {o}", "RUN_DIR", "a directory written by"),
    ("rerun {tmp} --id -1 --out {o}", "--id", ">= 0"),
    ("report {tmp} --worst -1", "--worst", ">= 0"),
    ("report {tmp} --holdout -3", "--holdout", ">= 0"),
    ("report {tmp} --confidence 1.5", "--confidence", "0 < confidence < 1"),
    ("report {tmp} --target-p nan", "--target-p", "1e-12 <= target-p < 1"),
    ("bench --batch 0", "--batch", ">= 1"),
    ("bench --tf -1 --dt 0.01", "--tf", "tf > 0 s"),
    ("falsify --out {o} --tf -1", "--tf", "tf > 0 s"),
    ("falsify --out {o} --tune-gains --tune-lr 0", "--tune-lr", "> 0"),
    ("sensitivity {study} --out {o} --confidence 2", "--confidence", "0 < confidence < 1"),
    ("certify {study} --cell 0 --target-p 0 --out {o}", "--target-p", "1e-12 <= target-p < 1"),
    ("certify {study} --cell 0 --target-p 0.01 --batch 0 --out {o}", "--batch", ">= 1"),
    ("map {study} --axes K1,K2 --target-p 2 --out {o}", "--target-p", "< 1"),
    # sizes from the memory estimate, and the other options of issue 29: before JAX too
    ("map {study} --axes K1,K2 --target-p 0.1 --coarse 100000 --out {o}", "--coarse",
     "<= 50000000"),
    ("map {study} --axes K1,K2 --target-p 0.1 --per-look 1000000000 --out {o}", "--per-look",
     "<= 50000000"),
    ("map {study} --axes K1,K2 --target-p 0.1 --looks 10000000000000000000 --out {o}", "--looks",
     "<= 50000000"),
    ("map {study} --axes K1,K2 --target-p 0.1 --chunk 100000000 --out {o}", "--chunk", "<= 5000"),
    ("map {study} --axes K1,K2 --target-p 0.1 --depth 8 --out {o}", "--depth", "--budget N"),
    ("map {study} --axes K1,K2 --target-p 0.1 --scheduler notaurl --out {o}", "--scheduler",
     "tcp://HOST:PORT"),
    ("map {study} --axes K1,K2 --target-p 1e-320 --out {o}", "--target-p", "1e-12 <="),
    ("map {study} --axes K1,K2 --target-p 0.1 --compare {tmp}/missing --out {o}", "--compare",
     "a directory"),
    ("certify {study} --set K1=0.002,K1=0.011,K2=40 --target-p 0.1 --out {o}", "--set",
     "each name once"),
    ("certify {study} --cell 0 --target-p 1e-320 --out {o}", "--target-p", "1e-12 <="),
    ("certify {study} --cell 0 --target-p 0.1 --batch 1000000000 --out {o}", "--batch",
     "<= 50000000"),
    ("sensitivity {study} --bootstrap 1000000000 --out {o}", "--bootstrap", "<= 50000000"),
    ("sensitivity {study} --scheduler tcp://h:0 --out {o}", "--scheduler", "port 1 ... 65535"),
    ("sweep {study} --scheduler host --out {o}", "--scheduler", "tcp://HOST:PORT"),
    ("report {tmp} --holdout 1000000000000", "--holdout", "<= 50000000"),
    ("report {tmp} --target-p 1e-320", "--target-p", "1e-12 <="),
]


def _allowed(allowed, sep=", ") -> str:
    return "allowed: " + sep.join(allowed)


# Names: the list each option accepts, checked (jaxguide.cli.args or argparse choices) before
# the library is imported; the expected text is the library's own list (jaxguide.model.names).
NAME_CASES = [
    ("simulate --scenario XX --out {o}", "--scenario", _allowed(names.SCENARIOS)),
    ("simulate --scenario ST --plant rigid --out {o}", "--plant", _allowed(names.PLANT_CHOICES)),
    ("simulate --scenario ST --law printed --out {o}", "--law", _allowed(names.LAWS)),
    ("simulate --scenario ST --integrator rk45 --out {o}", "--integrator",
     _allowed(names.INTEGRATORS)),
    ("simulate --scenario ST --hold fixed --out {o}", "--hold", _allowed(names.HOLD_CHOICES)),
    ("simulate --scenario ST --format gif --out {o}", "--format", _allowed(names.FIGURE_FORMATS)),
    ("reproduce --law neither --out {o}", "--law", _allowed(names.LAWS + ("both",))),
    ("reproduce --integrator rk45 --out {o}", "--integrator", _allowed(names.INTEGRATORS)),
    ("falsify --scenario XX --out {o}", "--scenario", _allowed(names.SCENARIOS)),
    ("falsify --plant rigid --out {o}", "--plant", _allowed(names.PLANT_CHOICES)),
    ("falsify --tune-gains --tune-names K1,K9 --out {o}", "--tune-names",
     "a comma-separated subset of " + ",".join(names.TUNE_NAMES)),
    ("falsify --init grid --out {o}", "--init", "allowed: uniform, vertices"),
    ("sensitivity {study} --method sobel --out {o}", "--method", "allowed: sobol, morris"),
    ("rerun {tmp} --id 0 --format gif --out {o}", "--format", _allowed(names.FIGURE_FORMATS)),
    ("report {tmp} --format gif", "--format", _allowed(names.FIGURE_FORMATS)),
    ("simulate-all --out {o}", "COMMAND", "allowed: simulate, reproduce, sweep"),
]


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("clierr")
    (tmp / "bad.toml").write_text('name = "x"\n[sim\n')
    (tmp / "ok.toml").write_text('name = "x"\nsamples = 4\n[base]\nscenario = "MT"\n')
    return dict(tmp=tmp, o=tmp / "out", study=tmp / "ok.toml", bad=tmp / "bad.toml")


@pytest.mark.parametrize("argv,option,allowed", CASES + NAME_CASES,
                         ids=[c[0].split()[0] + ":" + c[1] for c in CASES + NAME_CASES])
def test_bad_value_exits_2_fast_without_jax(paths, argv, option, allowed):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", PROBE, *argv.format(**paths).split()],
                       capture_output=True, text=True, timeout=60)
    wall = time.perf_counter() - t0
    assert r.stdout.split() == ["nojax", "2"], (argv, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"jaxguide: error: {option}: ") and allowed in lines[0], lines[0]
    # the whole process, interpreter included: 0.1 s when idle; the bound leaves room for a
    # loaded CI machine (importing JAX alone takes 1-2 s; "nojax" above is the exact check)
    assert wall < 3.0, (argv, wall)
    assert not paths["o"].exists()           # refused before anything was written


def test_validation_reexports_the_jax_free_errors():
    from jaxguide.sim import errors, validation

    for name in ("InputError", "GuaranteeWarning", "MAX_STEPS", "n_steps",
                 "guidance_period_steps", "check_memory"):
        assert getattr(validation, name) is getattr(errors, name), name
    assert issubclass(errors.InputError, ValueError)


def test_a_name_in_another_case_is_accepted_as_the_library_spells_it():
    from jaxguide.cli import args as checks

    assert checks.check_choice("--scenario", "cvt", names.SCENARIOS) == "CVT"
    assert checks.check_choice("--law", "AS_PRINTED", names.LAWS) == "as_printed"


def test_other_argparse_errors_are_one_line_too():
    r = subprocess.run([sys.executable, "-m", "jaxguide.cli", "simulate", "--scenario", "ST"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith("jaxguide: error: the following arguments are required: --out "
                               "(see 'jaxguide simulate --help')"), r.stderr


def test_name_lists_have_one_jax_free_home():
    """jaxguide.model.names imports nothing (so neither JAX), and every module that gives a
    list its meaning re-exports that very tuple (one definition, no copies)."""
    tree = ast.parse(open(names.__file__).read())
    imports = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert [getattr(n, "module", None) for n in imports] == ["__future__"]
    r = subprocess.run([sys.executable, "-c", "import sys, jaxguide.model.names; "
                        "print(sorted(m for m in sys.modules if m.startswith(('jax', 'numpy'))))"],
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "['jaxguide', 'jaxguide.model', 'jaxguide.model.names']", r.stdout
    from jaxguide.analysis import reproduce, tuning
    from jaxguide.model import disturbances, params, plants, scenarios

    for mod, name in ((scenarios, "SCENARIOS"), (plants, "PLANT_CHOICES"),
                      (params, "PLANT_MODELS"), (params, "HOLD_CHOICES"), (params, "LAG_CHOICES"),
                      (disturbances, "DISTURBANCE_PRESETS"), (reproduce, "LAWS"),
                      (tuning, "TUNE_NAMES")):
        assert getattr(mod, name) is getattr(names, name), (mod.__name__, name)
    from jaxguide.sim.stepkit import INTEGRATORS

    assert tuple(INTEGRATORS) == names.INTEGRATORS   # the step functions, keyed by these names
