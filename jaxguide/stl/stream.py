"""Streaming quantitative robustness of the study's requirements inside the scan.

Each requirement (:mod:`jaxguide.stl.formula`) is evaluated at t = 0.  Its temporal
operators do not nest, so each one is a *node* whose operand is a function of one
sample, and its robustness at t = 0 is a running extremum over the samples of its
window [k0, k1] (indices k0 = ⌈t0/dt⌉, k1 = ⌊t1/dt⌋):

* ``always``: running min of the operand over the window; ``eventually``: running max;
* ``p until q``: the running max over the window of min(q_k, P_k), where P_k is the
  running min of p over the samples before k (rtamt's discrete-time semantics).

So the carry holds two (until: four) arrays per node, O(1) memory in tf.  A comparison
outside every temporal operator is a node with the window [0, 0].  The boolean
combination of the nodes is computed once, after the scan (:func:`finalize`).

**Stopped runs.**  Once the run stops (ε left (−a, b), or the state became
non-finite: :attr:`jaxguide.model.metrics.Accumulator.stopped`) the state is frozen,
and so is every signal, t included: the operands keep the value of the last folded sample (the
crossing's, or the last finite one) for the remaining samples up to tf — a window
that opens after the stop sees the frozen state (also when the scan ends early because
every run of the batch stopped: :func:`flush`).  A non-finite run has robustness
−inf (no verdict is not a success), like :func:`jaxguide.model.metrics.compared_margin`.

What recompiles: the formulas' structure, windows and numeric thresholds are static
(``SimConfig.requirements``); the constants ``a``, ``b``, ``r_d`` are the engagement's
traced parameters.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax.numpy as jnp

from jaxguide.stl import formula as F


class Node(NamedTuple):
    op: str          # always, eventually, until
    k0: int
    k1: int
    f: object
    g: object = None


class Ref(NamedTuple):
    index: int       # into Plan.nodes


class Plan(NamedTuple):
    nodes: tuple
    tops: tuple      # (name, boolean tree over Ref)


def _lift(node, nodes: list, dt: float, n_steps: int):
    """The boolean tree above the temporal nodes, each node appended to ``nodes``."""
    if isinstance(node, F.Not):
        return F.Not(_lift(node.f, nodes, dt, n_steps))
    if isinstance(node, F.BoolOp):
        return F.BoolOp(node.op, _lift(node.lhs, nodes, dt, n_steps),
                        _lift(node.rhs, nodes, dt, n_steps))
    if isinstance(node, F.Cmp):
        nodes.append(Node("always", 0, 0, node))
    else:
        k0 = math.ceil(node.t0 / dt - 1e-9)
        k1 = n_steps if node.t1 is None else min(n_steps, math.floor(node.t1 / dt + 1e-9))
        nodes.append(Node(node.op, k0, k1, node.f, node.g))
    return Ref(len(nodes) - 1)


@functools.lru_cache(maxsize=64)
def plan(signature: tuple, dt: float, n_steps: int) -> Plan:
    """The nodes and top-level trees of ``SimConfig.requirements`` at this step."""
    nodes: list = []
    tops = tuple((name, _lift(F.parse_formula(text), nodes, dt, n_steps))
                 for name, text in signature)
    return Plan(tuple(nodes), tops)


def signals(t, r, rdot, v_err, cmd, bounds, tf: float) -> dict:
    """The named signals (:data:`jaxguide.stl.formula.SIGNALS`) and constants of a sample."""
    eps = r - bounds.r_d
    lat2 = cmd.a_gamma * cmd.a_gamma + cmd.a_chi * cmd.a_chi
    return dict(eps=eps, r=r, rdot=rdot, margin=jnp.minimum(bounds.b - eps, eps + bounds.a),
                v_err=v_err, a_lat=jnp.sqrt(lat2), a_r=cmd.a_r,
                a_norm=jnp.sqrt(cmd.a_r * cmd.a_r + lat2), t=t, a=bounds.a, b=bounds.b,
                r_d=bounds.r_d, tf=tf)


def value(node, sig: dict):
    """Robustness of a formula without temporal operators (or the value of an
    expression) at one sample."""
    if isinstance(node, F.Num):
        return node.value
    if isinstance(node, F.Var):
        return sig[node.name]
    if isinstance(node, F.Neg):
        return -value(node.x, sig)
    if isinstance(node, F.Abs):
        return jnp.abs(value(node.x, sig))
    if isinstance(node, F.Not):
        return -value(node.f, sig)
    lhs, rhs = value(node.lhs, sig), value(node.rhs, sig)
    if isinstance(node, F.Arith):
        return _ARITH[node.op](lhs, rhs)
    if isinstance(node, F.Cmp):
        return rhs - lhs if node.op in ("<", "<=") else lhs - rhs
    return _combine(node.op, lhs, rhs)


_ARITH = {"+": lambda x, y: x + y, "-": lambda x, y: x - y, "*": lambda x, y: x * y,
          "/": lambda x, y: x / y}


def _combine(op: str, lhs, rhs):
    if op == "and":
        return jnp.minimum(lhs, rhs)
    if op == "or":
        return jnp.maximum(lhs, rhs)
    return jnp.maximum(-lhs, rhs)          # implies


def init(pl: Plan, sig: dict, go):
    """The node states holding the t = 0 sample (``go``: it is finite)."""
    like = jnp.zeros_like(sig["eps"])
    state = []
    for nd in pl.nodes:
        f = value(nd.f, sig) + like
        if nd.op == "until":
            state.append((like - jnp.inf, like + jnp.inf, f, value(nd.g, sig) + like))
        else:
            state.append((like + (jnp.inf if nd.op == "always" else -jnp.inf), f))
    return update(pl, tuple(state), 0, sig, go, True)


def update(pl: Plan, state: tuple, k, sig: dict, go, active):
    """Fold in sample k: its own signals where ``go`` (a running, finite sample), the
    last folded ones where the run has stopped; nothing on a padding step (``active``)."""
    out = []
    for nd, st in zip(pl.nodes, state):
        inw = active & (k >= nd.k0) & (k <= nd.k1)
        f = jnp.where(go, value(nd.f, sig), _last(nd, st)[0])
        g = None if nd.g is None else jnp.where(go, value(nd.g, sig), st[3])
        out.append(_fold(nd, st, f, g, inw, active))
    return tuple(out)


def flush(pl: Plan, state: tuple, k_done):
    """The states as if the frozen last sample had been folded in up to tf, after a scan
    that ended early at sample ``k_done`` (every run stopped: the remaining samples repeat
    the last one, and a min or max takes a repeated value once)."""
    return tuple(_fold(nd, st, *_last(nd, st), k_done < nd.k1, True)
                 for nd, st in zip(pl.nodes, state))


def _last(nd: Node, st: tuple):
    """The operands' values at the last folded sample."""
    return (st[2], st[3]) if nd.op == "until" else (st[1], None)


def _fold(nd: Node, st: tuple, f, g, inw, active):
    if nd.op == "always":
        return jnp.where(inw, jnp.minimum(st[0], f), st[0]), f
    if nd.op == "eventually":
        return jnp.where(inw, jnp.maximum(st[0], f), st[0]), f
    best = jnp.where(inw, jnp.maximum(st[0], jnp.minimum(g, st[1])), st[0])
    return best, jnp.where(active, jnp.minimum(st[1], f), st[1]), f, g


def _top(tree, vals):
    if isinstance(tree, Ref):
        return vals[tree.index]
    if isinstance(tree, F.Not):
        return -_top(tree.f, vals)
    return _combine(tree.op, _top(tree.lhs, vals), _top(tree.rhs, vals))


def finalize(pl: Plan, state: tuple, nonfinite) -> dict:
    """``robustness.<name>`` (−inf where the state became non-finite) and
    ``satisfied.<name>`` (robustness > 0) of every requirement."""
    vals = [st[0] for st in state]
    out = {}
    for name, tree in pl.tops:
        rob = jnp.where(nonfinite, -jnp.inf, _top(tree, vals))
        out[f"robustness.{name}"] = rob
        out[f"satisfied.{name}"] = rob > 0
    return out
