"""The loops of one time step of the sweep's compiled chunk, from XLA's optimized HLO.

    python -m benchmarks.step_hlo [--rows 1024] [--x64] [--top 20] [--dump FILE]

Compiles the sweep's chunk program (:class:`jaxguide.study.chunks.ChunkRunner`'s function,
the benchmark workload of :mod:`jaxguide.sim.workload`, one device) and reads the body of
the time scan's ``while`` loop: every fusion there is one loop over the rows per step.
For each: output shape, operand count, bytes read and written per engagement (operands +
output, as XLA's cost analysis counts them), the elementwise ops it executes per
engagement (each op of a loop fusion runs once per *output* element, so a (rows,) value
inside a (3, rows) fusion runs three times) and the source line it comes from.
``jaxguide bench --flops`` compiles one step outside the scan instead, which XLA fuses
differently (fewer loops: no carried loop-invariant parameters); this is the program a
sweep runs.
"""

from __future__ import annotations

import argparse
import re
import sys

_SKIP = {"parameter", "constant", "broadcast", "bitcast", "slice", "reshape", "iota", "tuple",
         "get-tuple-element", "dynamic-slice", "copy"}
_BYTES = {"pred": 1, "f64": 8, "s64": 8, "u64": 8}


def _size(dims: str) -> int:
    n = 1
    for d in re.findall(r"\d+", dims):
        n *= int(d)
    return n


def _computation(txt: str, name: str) -> str:
    m = re.search(r"\n" + re.escape(name) + r" [^\n]*\{\n(.*?)\n\}\n", txt, re.S)
    return m.group(1) if m else ""


def scan_body(txt: str) -> str:
    """The largest ``while`` body of an HLO module: the time scan's step."""
    names = re.findall(r"while\([^)]*\)[^\n]*body=(%[\w.\-]+)", txt)
    return max((_computation(txt, n) for n in names), key=len)


def _sources(txt: str) -> dict:
    """stack_frame_id -> 'function:line' of that (innermost) frame."""
    sec = [txt.find(k) for k in ("FunctionNames", "FileLocations", "StackFrames")]
    if min(sec) < 0:
        return {}
    funcs = dict(re.findall(r'^(\d+) "([^"]+)"', txt[sec[0]:sec[1]], re.M))
    locs = {i: f"{funcs.get(fn, '?')}:{line}" for i, fn, line in re.findall(
        r"^(\d+) \{file_name_id=\d+ function_name_id=(\d+) line=(\d+)", txt[sec[1]:sec[2]], re.M)}
    return {f: locs.get(loc, "?")
            for f, loc in re.findall(r"^(\d+) \{file_location_id=(\d+)", txt[sec[2]:], re.M)}


def fusions(txt: str, rows: int) -> list[dict]:
    """One dict per loop fusion of the scan body."""
    body, src = scan_body(txt), _sources(txt)
    nbytes = {}
    for m in re.finditer(r"^\s*(?:ROOT )?(%[\w.\-]+) = (\w+)\[([\d,]*)\]", body, re.M):
        nbytes[m.group(1)] = _size(m.group(3)) * _BYTES.get(m.group(2), 4)
    out = []
    for m in re.finditer(r"^\s*(%[\w.\-]+) = (\w+\[[\d,]*\])\S* fusion\((.*?)\), kind=\w+, "
                         r"calls=(%[\w.\-]+)(.*)$", body, re.M):
        ops = re.findall(r"%[\w.\-]+", m.group(3))
        n_ops = sum(1 for op in re.findall(r"= \w+\[[\d,]*\]\S* ([\w\-]+)\(", _computation(txt, m.group(4)))
                    if op not in _SKIP)
        frame = re.search(r"stack_frame_id=(\d+)", m.group(5))
        out.append(dict(name=m.group(1), shape=m.group(2), operands=len(ops),
                        bytes=(sum(nbytes.get(o, 0) for o in ops) + nbytes.get(m.group(1), 0)) / rows,
                        executed=n_ops * _size(m.group(2).split("[")[1]) / rows,
                        source=src.get(frame.group(1), "?") if frame else "?"))
    return out


def compile_chunk(rows: int) -> str:
    """Optimized HLO text of the sweep's chunk on ``rows`` workload engagements."""
    import jax   # lazy (these four): --help without JAX
    import jax.numpy as jnp  # lazy
    from jaxguide.sim import workload as wl  # lazy
    from jaxguide.study import chunks  # lazy
    fn = chunks._compiled_chunk_fn(wl.workload_config(100))
    lowered = fn.lower(jax.random.key(0), jnp.arange(rows, dtype=jnp.int32), wl.tile_params(rows))
    return lowered.compile().as_text()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1024)
    ap.add_argument("--x64", action="store_true")
    ap.add_argument("--top", type=int, default=20, help="loops listed, by bytes")
    ap.add_argument("--dump", default=None, help="also write the HLO text here")
    args = ap.parse_args(argv)
    import jax   # lazy: --help without JAX
    jax.config.update("jax_enable_x64", args.x64)
    txt = compile_chunk(args.rows)
    if args.dump:
        open(args.dump, "w").write(txt)
    fs = fusions(txt, args.rows)
    for f in sorted(fs, key=lambda f: -f["bytes"])[:args.top]:
        print(f"{f['bytes']:7.1f} B {f['executed']:6.0f} ops {f['operands']:3d} operands "
              f"{f['shape']:16s} {f['source']}")
    print(f"loops per step {len(fs)}, bytes per engagement-step {sum(f['bytes'] for f in fs):.0f}, "
          f"executed elementwise ops {sum(f['executed'] for f in fs):.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
