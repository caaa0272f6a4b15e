"""benchmarks/step_hlo.py reads the loops of the time scan's while body from optimized HLO text."""

from __future__ import annotations

from benchmarks import step_hlo

HLO = """HloModule m

FunctionNames
1 "metrics_update"

FileLocations
1 {file_name_id=1 function_name_id=1 line=42 end_line=42 column=1 end_column=2}

StackFrames
1 {file_location_id=1 parent_frame_id=1}

%fused_a (p0: f32[3,8]) -> f32[8] {
  %p0 = f32[3,8]{1,0} parameter(0)
  %s = f32[1,8]{1,0} slice(%p0), slice={[0:1], [0:8]}
  %m = f32[1,8]{1,0} multiply(%s, %s)
  ROOT %b = f32[8]{0} bitcast(%m)
}

%fused_b (p0: f32[8]) -> f32[3,8] {
  %p0 = f32[8]{0} parameter(0)
  %x = f32[3,8]{1,0} broadcast(%p0), dimensions={1}
  %y = f32[3,8]{1,0} add(%x, %x)
  ROOT %z = f32[3,8]{1,0} multiply(%y, %x)
}

%small_body (t: (f32[8])) -> (f32[8]) {
  %t = (f32[8]{0}) parameter(0)
  ROOT %r = (f32[8]{0}) tuple(%t)
}

%step_body (t: (s32[], f32[3,8])) -> (s32[], f32[3,8]) {
  %t = (s32[], f32[3,8]{1,0}) parameter(0)
  %v = f32[3,8]{1,0} get-tuple-element(%t), index=1
  %a = f32[8]{0} fusion(%v), kind=kLoop, calls=%fused_a, metadata={op_name="x" stack_frame_id=1}
  %b = f32[3,8]{1,0} fusion(%a), kind=kLoop, calls=%fused_b
  %i = s32[] get-tuple-element(%t), index=0
  ROOT %r = (s32[], f32[3,8]{1,0}) tuple(%i, %b)
}

ENTRY %main (x: f32[3,8]) -> f32[3,8] {
  %w1 = (f32[8]{0}) while(%q), condition=%c, body=%small_body
  %w2 = (s32[], f32[3,8]{1,0}) while(%p), condition=%c, body=%step_body
}
"""


def test_loops_of_the_largest_while_body():
    fs = step_hlo.fusions(HLO, rows=8)
    assert [f["name"] for f in fs] == ["%a", "%b"]
    a, b = fs
    assert a["operands"] == 1 and a["bytes"] == (3 * 8 + 8) * 4 / 8
    assert a["executed"] == 1 and a["source"] == "metrics_update:42"   # one multiply per row
    assert b["executed"] == 2 * 3 and b["source"] == "?"               # add, multiply per element
