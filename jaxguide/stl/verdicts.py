"""Per-requirement verdicts of a results table (the ``robustness.<name>`` /
``satisfied.<name>`` columns of :func:`jaxguide.study.chunks.requirement_columns`)."""

from __future__ import annotations

import numpy as np

from jaxguide.model.metrics import failed
from jaxguide.sim.errors import InputError
from jaxguide.stl.formula import DEFAULT


def names(df) -> list[str]:
    """The requirements a results table has columns for, the default barrier first."""
    found = [c.split(".", 1)[1] for c in df.columns if str(c).startswith("satisfied.")]
    return sorted(found, key=lambda n: (n != DEFAULT[0], found.index(n)))


def stated(df) -> bool:
    """Whether the study stated requirements of its own (more than the default)."""
    return any(n != DEFAULT[0] for n in names(df))


def table(df) -> list[dict]:
    """Per requirement: engagements, failures (not satisfied; a non-finite run fails),
    failure rate, and the worst engagement by robustness (lowest; −inf: non-finite)."""
    out = []
    for name in names(df):
        sat = df[f"satisfied.{name}"].to_numpy(dtype=bool)
        rob = df[f"robustness.{name}"].to_numpy(dtype=float)
        n = len(df)
        i = int(np.argmin(np.where(np.isnan(rob), -np.inf, rob))) if n else None
        out.append({"name": name, "engagements": n, "failures": int((~sat).sum()),
                    "failure_rate": float((~sat).mean()) if n else float("nan"),
                    "worst_robustness": None if i is None else float(rob[i]),
                    "worst_id": None if i is None else int(df["id"].iloc[i])})
    return out


def format_lines(rows: list[dict]) -> list[str]:
    """One closing line per requirement."""
    return [f"requirement {r['name']}: {r['failures']} of {r['engagements']} fail "
            f"({100 * r['failure_rate']:.1f}%), worst robustness {r['worst_robustness']:.4g} "
            f"(id {r['worst_id']})" for r in rows if r["engagements"]]


def check_requirement(study, name: str) -> str:
    """``name`` if ``study`` (a :class:`~jaxguide.study.spec.Study`) reports that requirement:
    its own, or the default barrier (``--requirement``)."""
    allowed = [DEFAULT[0]] + [r.name for r in study.requirements]
    if name not in allowed:
        raise InputError(f"--requirement: {name!r} is not a requirement of the study; "
                         f"allowed: {', '.join(allowed)}")
    return name


def failures(df, name: str | None):
    """The failure mask of requirement ``name`` (None: :func:`jaxguide.model.metrics.failed`,
    the barrier verdict, which ``satisfied.barrier`` negates)."""
    if name is None:
        return failed(df)
    return ~df[f"satisfied.{name}"].to_numpy(dtype=bool)
