"""A parsed, checked study (:class:`Study`), its fingerprint and its static configuration.

:func:`jaxguide.study.parse.parse_study` builds a :class:`Study`;
:func:`jaxguide.study.table.expand` turns it into the engagement table.
:meth:`Study.fingerprint` hashes everything that determines the results (not
the name, description or chunk size); a run directory is resumed only by a
study with the same fingerprint, so its bytes must never change.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jaxguide.model.params import SimConfig
from jaxguide.model.plants import resolve_plant
from jaxguide.sim.jsonio import to_jsonable
from jaxguide.stl.formula import signature
from jaxguide.study.copula import Correlation
from jaxguide.study.dists import Dist


@dataclass(frozen=True)
class Source:
    """Where a parameter value comes from (for messages): a key like ``grid.K2``."""

    key: str
    name: str                 # addressable parameter name
    columns: tuple[str, ...]


@dataclass(frozen=True)
class Axis:
    source: Source
    values: np.ndarray        # float64, shape (n,)


@dataclass(frozen=True)
class Dispersion:
    source: Source
    dist: Dist


def _repr_nonfinite(x):
    """JSON-native with Inf/NaN spelled ``"inf"`` etc. (the fingerprint's spelling)."""
    return to_jsonable(x, nonfinite="repr")


@dataclass
class Study:
    """A parsed, checked study (before expansion)."""

    name: str
    description: str
    seed: int
    samples: int
    sampler: str
    chunk: int
    tf: float
    dt: float
    integrator: str
    law: str
    ss_fraction: float
    scenario: str
    plant: str
    family: str
    fixed: list[tuple[Source, Any]] = field(default_factory=list)   # value: float or 3-list
    axes: list[Axis] = field(default_factory=list)
    dispersions: list[Dispersion] = field(default_factory=list)
    raw: dict = field(default_factory=dict)
    text: str | None = None    # the source text when read from a file
    replicates: int = 1        # independent randomizations of an lhs / sobol design per cell
    hold: str = "inertial"     # [sim] hold: SimConfig.hold
    lag: str = "vector"        # [sim] lag: SimConfig.lag
    correlation: Correlation | None = None   # [correlation]: a copula over some dispersions
    refine: bool = True        # [sim] refine: converged verdicts (jaxguide.study.refine)
    requirements: tuple = ()   # [[requirement]]: jaxguide.stl.formula.Requirement, in order

    @property
    def n_cells(self) -> int:
        return int(np.prod([len(ax.values) for ax in self.axes])) if self.axes else 1

    @property
    def n_engagements(self) -> int:
        return self.n_cells * self.samples

    @property
    def sets_guidance_period(self) -> bool:
        """Whether the study sets ``guidance_dt`` (a sampled-guidance period in seconds,
        which refining the integration step keeps)."""
        sources = [s for s, _ in self.fixed] + [a.source for a in self.axes] + \
            [d.source for d in self.dispersions]
        return any(s.name == "guidance_dt" for s in sources)

    @property
    def grid_names(self) -> list[str]:
        return [ax.source.name for ax in self.axes]

    def canonical(self) -> dict:
        """Everything that determines the results (not name, description, chunk).

        Grid values and distribution parameters spell Inf/NaN as ``"inf"`` etc.;
        fixed values are kept as given (so existing fingerprints stay valid).
        """
        out = {
            "seed": self.seed, "samples": self.samples, "sampler": self.sampler,
            "sim": {"tf": self.tf, "dt": self.dt, "integrator": self.integrator,
                    "law": self.law, "ss_fraction": self.ss_fraction},
            "scenario": self.scenario, "plant": self.plant, "family": self.family,
            "fixed": [[s.name, v] for s, v in self.fixed],
            "axes": [[ax.source.name, [_repr_nonfinite(v) for v in ax.values]] for ax in self.axes],
            "dispersions": [[d.source.name, {k: _repr_nonfinite(v) for k, v in d.dist.canonical().items()}]
                            for d in self.dispersions],
        }
        if self.replicates != 1:      # only then: the fingerprints of existing studies stay
            out["replicates"] = self.replicates
        if self.correlation is not None:   # likewise
            out["correlation"] = self.correlation.canonical()
        for key, default in (("hold", "inertial"), ("lag", "vector"), ("refine", True)):  # likewise
            if getattr(self, key) != default:
                out["sim"][key] = getattr(self, key)
        if self.requirements:         # likewise: only a study that states requirements
            out["requirements"] = [list(pair) for pair in signature(self.requirements)]
        return out

    def fingerprint(self) -> str:
        blob = json.dumps(self.canonical(), sort_keys=True, default=_repr_nonfinite)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def config(self, random_inputs: bool) -> SimConfig:
        return SimConfig.from_duration(self.tf, self.dt, integrator=self.integrator, law=self.law,
                                       random_inputs=bool(random_inputs),
                                       ss_fraction=self.ss_fraction,
                                       plant=resolve_plant(self.plant)[0], hold=self.hold,
                                       lag=self.lag, requirements=signature(self.requirements))
