"""Requirements as Signal Temporal Logic formulas: grammar, parser, checks (no JAX).

A requirement is a formula over the signals every sample of a run has
(:data:`SIGNALS`) and the per-engagement constants ``a``, ``b``, ``r_d`` (and ``tf``).
Parsing and checking import only the standard library, so a bad formula is one
:class:`~jaxguide.sim.errors.InputError` line before JAX loads.

Grammar (lowest precedence first; keywords are words)::

    formula  := or ['implies' formula]                      right-associative
    or       := and {'or' and}
    and      := until {'and' until}
    until    := unary ['until' [window] unary]
    unary    := 'not' unary | 'always' [window] unary | 'eventually' [window] unary
              | '(' formula ')' | expr cmp expr             cmp: < <= > >=
    expr     := term {('+' | '-') term};  term := factor {('*' | '/') factor}
    factor   := number | name | 'abs' '(' expr ')' | '-' factor | '(' expr ')'
    window   := '[' time ',' time ']'                        time: seconds or 'tf'

Semantics: quantitative (robustness) STL in discrete time on the samples t_k = k dt,
evaluated at t = 0: ``e1 < e2`` has robustness e2 − e1 (``>``: e1 − e2; ``<=``/``>=``
the same), ``not`` negates, ``and``/``or`` are min/max, ``p implies q`` is
``(not p) or q``; ``always[t0,t1] p`` is the min of p over the samples in [t0, t1],
``eventually`` the max, and ``p until[t0,t1] q`` is max over t' in [t0, t1] of
min(q(t'), min of p over [0, t')) (rtamt's discrete-time semantics).  A missing
window is [0, tf].  Outside a temporal operator a comparison is read at t = 0.

Restriction: temporal operators do not nest (an operand of a temporal operator is
a boolean combination of comparisons), so each one streams in O(1) memory
(:mod:`jaxguide.stl.stream`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from jaxguide.sim.errors import InputError

#: Signals at every sample, with what they are.
SIGNALS = {
    "eps": "r - r_d, m", "r": "range, m", "rdot": "range rate, m/s",
    "margin": "min(b - eps, eps + a), m", "v_err": "speed error V_P - V_d, m/s",
    "a_lat": "lateral command sqrt(a_gamma^2 + a_chi^2), m/s^2",
    "a_r": "radial command, m/s^2", "a_norm": "|a| of the commanded body acceleration, m/s^2",
    "t": "time, s",
}
#: Per-engagement constants (``tf``: the run's duration).
CONSTANTS = ("a", "b", "r_d", "tf")
FUNCTIONS = ("abs",)
CMP_OPS = ("<", "<=", ">", ">=")
KEYWORDS = ("not", "and", "or", "implies", "always", "eventually", "until")

#: The requirement a study without ``[[requirement]]`` is judged by: today's barrier verdict.
DEFAULT = ("barrier", "always (eps > -a and eps < b)")
NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


# --------------------------------------------------------------------------- AST

@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class Var:
    name: str        # a signal or a constant


@dataclass(frozen=True)
class Neg:
    x: object


@dataclass(frozen=True)
class Abs:
    x: object


@dataclass(frozen=True)
class Arith:
    op: str          # + - * /
    lhs: object
    rhs: object


@dataclass(frozen=True)
class Cmp:
    op: str          # < <= > >=
    lhs: object
    rhs: object


@dataclass(frozen=True)
class Not:
    f: object


@dataclass(frozen=True)
class BoolOp:
    op: str          # and, or, implies
    lhs: object
    rhs: object


@dataclass(frozen=True)
class Temporal:
    op: str          # always, eventually, until
    t0: float
    t1: float | None  # None: the window ends at tf
    f: object        # operand (until: the left one)
    g: object = None  # until: the right operand


def is_temporal(node) -> bool:
    return isinstance(node, Temporal)


def children(node) -> tuple:
    if isinstance(node, (Neg, Abs)):
        return (node.x,)
    if isinstance(node, (Arith, Cmp, BoolOp)):
        return (node.lhs, node.rhs)
    if isinstance(node, Not):
        return (node.f,)
    if isinstance(node, Temporal):
        return (node.f,) if node.g is None else (node.f, node.g)
    return ()


def _num(v: float) -> str:
    return repr(float(v))


def to_text(node, rtamt: bool = False) -> str:
    """The formula fully parenthesized (its canonical spelling; ``rtamt=True``: rtamt's
    syntax, windows ``[t0:t1]``)."""
    sep = ":" if rtamt else ", "
    if isinstance(node, Num):
        return _num(node.value)
    if isinstance(node, Var):
        return node.name
    if isinstance(node, Neg):
        return f"(-{to_text(node.x, rtamt)})"
    if isinstance(node, Abs):
        return f"abs({to_text(node.x, rtamt)})"
    if isinstance(node, (Arith, Cmp)):
        return f"({to_text(node.lhs, rtamt)} {node.op} {to_text(node.rhs, rtamt)})"
    if isinstance(node, Not):
        return f"(not {to_text(node.f, rtamt)})"
    if isinstance(node, BoolOp):
        return f"({to_text(node.lhs, rtamt)} {node.op} {to_text(node.rhs, rtamt)})"
    t1 = "tf" if node.t1 is None else _num(node.t1)
    win = f"[{_num(node.t0)}{sep}{t1}]"
    if node.op == "until":
        return f"({to_text(node.f, rtamt)} until{win} {to_text(node.g, rtamt)})"
    return f"({node.op}{win} {to_text(node.f, rtamt)})"


# --------------------------------------------------------------------------- parser

_TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)"
                    r"|([A-Za-z_][A-Za-z0-9_]*)|(<=|>=|->|[<>()\[\],:+\-*/]))")


class _Fail(Exception):
    """A syntax error at a token position (turned into an InputError naming the field)."""

    def __init__(self, msg: str, pos: int):
        super().__init__(msg)
        self.pos = pos


def _tokens(text: str) -> list[tuple[str, str, int]]:
    out, i = [], 0
    while i < len(text):
        if text[i:].strip() == "":
            break
        m = _TOKEN.match(text, i)
        if not m:
            j = len(text) - len(text[i:].lstrip())
            raise _Fail(f"unexpected character {text[j]!r}", j)
        kind = "num" if m.group(1) else "name" if m.group(2) else "op"
        out.append((kind, m.group(m.lastindex), m.start(m.lastindex)))
        i = m.end()
    out.append(("end", "", len(text)))
    return out


class _Parser:
    def __init__(self, text: str):
        self.toks = _tokens(text)
        self.i = 0

    def peek(self):
        return self.toks[self.i]

    def take(self, value=None):
        tok = self.toks[self.i]
        if value is not None and tok[1] != value:
            shown = tok[1] or "end of formula"
            raise _Fail(f"expected {value!r}, found {shown!r}", tok[2])
        self.i += 1
        return tok

    def at(self, value) -> bool:
        return self.peek()[1] == value and self.peek()[0] != "num"

    # formulas
    def formula(self):
        lhs = self.or_()
        if self.at("implies") or self.at("->"):
            self.take()
            return BoolOp("implies", lhs, self.formula())
        return lhs

    def or_(self):
        node = self.and_()
        while self.at("or"):
            self.take()
            node = BoolOp("or", node, self.and_())
        return node

    def and_(self):
        node = self.until()
        while self.at("and"):
            self.take()
            node = BoolOp("and", node, self.until())
        return node

    def until(self):
        lhs = self.unary()
        if self.at("until"):
            self.take()
            t0, t1 = self.window()
            return Temporal("until", t0, t1, lhs, self.unary())
        return lhs

    def unary(self):
        if self.at("not"):
            self.take()
            return Not(self.unary())
        for op in ("always", "eventually"):
            if self.at(op):
                self.take()
                t0, t1 = self.window()
                return Temporal(op, t0, t1, self.unary())
        start = self.i
        try:
            return self.comparison()
        except _Fail as err:
            if not self.toks[start][1] == "(":
                raise
            first = err
        self.i = start
        self.take("(")
        try:
            node = self.formula()
            self.take(")")
        except _Fail as err:
            raise max(first, err, key=lambda e: e.pos) from None
        return node

    def window(self):
        if not self.at("["):
            return 0.0, None
        self.take("[")
        t0 = self.time(allow_tf=False)
        if not (self.at(",") or self.at(":")):
            tok = self.peek()
            raise _Fail(f"expected ',' in the window, found {tok[1] or 'end of formula'!r}", tok[2])
        self.take()
        t1 = self.time(allow_tf=True)
        self.take("]")
        return t0, t1

    def time(self, allow_tf: bool):
        kind, value, pos = self.take()
        if kind == "num":
            return float(value)
        if allow_tf and value == "tf":
            return None
        raise _Fail(f"expected a time in seconds{' or tf' if allow_tf else ''}, found "
                    f"{value or 'end of formula'!r}", pos)

    # arithmetic
    def comparison(self):
        lhs = self.expr()
        kind, op, pos = self.peek()
        if op not in CMP_OPS or kind != "op":
            raise _Fail(f"expected a comparison ({', '.join(CMP_OPS)}), found "
                        f"{op or 'end of formula'!r}", pos)
        self.take()
        return Cmp(op, lhs, self.expr())

    def expr(self):
        node = self.term()
        while self.peek()[1] in ("+", "-") and self.peek()[0] == "op":
            op = self.take()[1]
            node = Arith(op, node, self.term())
        return node

    def term(self):
        node = self.factor()
        while self.peek()[1] in ("*", "/") and self.peek()[0] == "op":
            op = self.take()[1]
            node = Arith(op, node, self.factor())
        return node

    def factor(self):
        kind, value, pos = self.take()
        if kind == "num":
            return Num(float(value))
        if value == "-":
            return Neg(self.factor())
        if value == "(":
            node = self.expr()
            self.take(")")
            return node
        if kind == "name" and value not in KEYWORDS:
            if value in FUNCTIONS:
                self.take("(")
                node = self.expr()
                self.take(")")
                return Abs(node)
            if value not in SIGNALS and value not in CONSTANTS:
                raise _Fail(f"unknown signal {value!r}; allowed: "
                            f"{', '.join(SIGNALS)} (constants {', '.join(CONSTANTS)})", pos)
            return Var(value)
        raise _Fail(f"expected a signal, a number or '(', found {value or 'end of formula'!r}",
                    pos)


# --------------------------------------------------------------------------- checks

@dataclass(frozen=True)
class Requirement:
    """A named, checked requirement (``text``: the canonical spelling, :func:`to_text`)."""

    name: str
    formula: object
    text: str


def _check(node, field: str, tf: float, inside: bool = False) -> None:
    if isinstance(node, Temporal):
        if inside:
            raise InputError(f"{field}: {node.op} inside another temporal operator; allowed: "
                             "temporal operators over boolean combinations of comparisons "
                             "(no nesting)")
        t1 = tf if node.t1 is None else node.t1
        if not (math.isfinite(node.t0) and node.t0 >= 0 and node.t0 <= t1):
            raise InputError(f"{field}: {node.op} window [{node.t0:g}, {t1:g}] s is out of "
                             f"range; allowed: 0 <= t0 <= t1 <= tf = {tf:g} s")
        if t1 > tf * (1 + 1e-12):
            raise InputError(f"{field}: {node.op} window [{node.t0:g}, {t1:g}] s is longer "
                             f"than the run; allowed: t1 <= tf = {tf:g} s")
    for child in children(node):
        _check(child, field, tf, inside or isinstance(node, Temporal))


def parse_formula(text: str, field: str = "formula"):
    """The AST of one formula; an :class:`InputError` naming ``field`` if it does not parse."""
    if not isinstance(text, str) or not text.strip():
        raise InputError(f"{field}: expected a non-empty STL formula string, got {text!r}")
    try:
        p = _Parser(text)
        node = p.formula()
        if p.peek()[0] != "end":
            raise _Fail(f"unexpected {p.peek()[1]!r} after a complete formula", p.peek()[2])
    except _Fail as err:
        raise InputError(f"{field}: {err} at column {err.pos + 1} of {text!r}") from None
    return node


def requirement(name, formula, tf: float, where: str = "requirement") -> Requirement:
    """One checked requirement (``where``: how messages name it)."""
    if not (isinstance(name, str) and NAME_RE.match(name)):
        raise InputError(f"{where}.name: {name!r} is not allowed; allowed: a name of letters, "
                         "digits and '_' (a column name robustness.<name>)")
    field = f"requirement {name!r} formula"
    node = parse_formula(formula, field)
    _check(node, field, tf)
    return Requirement(name, node, to_text(node))


def parse_requirements(tables, tf: float) -> tuple[Requirement, ...]:
    """The ``[[requirement]]`` tables of a study (a list of ``{name, formula}``), checked."""
    if not isinstance(tables, list) or not tables:
        raise InputError("requirement: expected [[requirement]] tables with name and formula")
    out, seen = [], set()
    for i, tbl in enumerate(tables):
        where = f"requirement[{i}]"
        if not isinstance(tbl, dict):
            raise InputError(f"{where}: expected a table with name and formula")
        for k in tbl:
            if k not in ("name", "formula"):
                raise InputError(f"{where}.{k}: unknown key; allowed: name, formula")
        for k in ("name", "formula"):
            if k not in tbl:
                raise InputError(f"{where}.{k}: required")
        if tbl["name"] == DEFAULT[0]:
            raise InputError(f"{where}.name: {DEFAULT[0]!r} is the default requirement "
                             f"{DEFAULT[1]!r}, always reported; allowed: another name")
        req = requirement(tbl["name"], tbl["formula"], tf, where)
        if req.name in seen:
            raise InputError(f"{where}.name: {req.name!r} is repeated; allowed: distinct names")
        seen.add(req.name)
        out.append(req)
    return tuple(out)


def default_requirements(tf: float) -> tuple[Requirement, ...]:
    """The barrier requirement alone (:data:`DEFAULT`)."""
    return (requirement(*DEFAULT, tf),)


def signature(reqs) -> tuple[tuple[str, str], ...]:
    """``(name, canonical text)`` pairs: what the compiled program depends on (hashable)."""
    return tuple((r.name, r.text) for r in reqs)
