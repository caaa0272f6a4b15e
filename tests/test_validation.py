"""Host-side input validation: errors name the field (and the batch index), warnings
for the paper's merely sufficient conditions."""

from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxguide.model import scenarios
from jaxguide.sim import validation
from jaxguide.model.params import (SimConfig)
from jaxguide.sim.validation import GuaranteeWarning, InputError

CFG = SimConfig.from_duration(1.0, 0.01)


def base():
    return scenarios.paper_scenario("CVT", "uncertain")


def with_(p, **kw):
    """Replace fields of one of the sub-specs, e.g. with_(p, gains=dict(K1=0))."""
    out = p
    for part, fields in kw.items():
        sub = getattr(p, part)
        args = {f: getattr(sub, f) for f in sub.__dataclass_fields__}
        args.update({k: jnp.asarray(v, dtype=jnp.asarray(args[k]).dtype) for k, v in fields.items()})
        out = out.replace(**{part: type(sub)(**args)})
    return out


def check_error(p, field, cfg=CFG, match=None):
    with pytest.raises(InputError) as exc:
        validation.validate(p, cfg, warn=False)
    msg = str(exc.value)
    assert msg.startswith(f"{field}:"), msg
    assert "allowed" in msg and "\n" not in msg, msg
    if match:
        assert match in msg, msg
    return msg


@pytest.mark.parametrize("name", scenarios.SCENARIOS)
@pytest.mark.parametrize("plant", ["kinematic", "uncertain"])
def test_paper_inputs_pass_without_warnings(name, plant):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validation.validate(scenarios.paper_scenario(name, plant), CFG)


BAD = [
    ("a", dict(bounds=dict(a=0.0))),
    ("a", dict(bounds=dict(a=-1.0))),
    ("b", dict(bounds=dict(b=0.0))),
    ("b", dict(bounds=dict(b=-3.0))),
    ("a", dict(bounds=dict(a=9.0))),                 # a > r_d = 8: r_T < 0
    ("V_d", dict(bounds=dict(V_d=0.0))),
    ("V_d", dict(bounds=dict(V_d=-5.0))),
    ("r_d", dict(bounds=dict(r_d=0.0))),
    ("K1", dict(gains=dict(K1=0.0))),
    ("K1", dict(gains=dict(K1=-0.008))),
    ("K2", dict(gains=dict(K2=0.0))),
    ("K2", dict(gains=dict(K2=-30.0))),
    ("K_v", dict(gains=dict(K_v=0.0))),
    ("w1", dict(gains=dict(w1=0.0))),
    ("w2", dict(gains=dict(w2=-0.5))),
    ("phi", dict(gains=dict(phi=-0.1))),
    ("D_min", dict(limits=dict(D_min=0.0))),
    ("a_lat_max", dict(limits=dict(a_lat_max=0.0))),
    ("a_r_max", dict(limits=dict(a_r_max=-1.0))),
    ("V_P0", dict(init=dict(V_P0=0.0))),
    ("r0", dict(init=dict(r0=30.0))),               # ε(0) = 22 > b = 15
    ("r0", dict(init=dict(r0=23.0))),               # ε(0) = b: the set is open
    ("r0", dict(init=dict(r0=3.0))),                # ε(0) = −a
    ("r0", dict(init=dict(r0=2.0))),                # ε(0) < −a
    ("target.body_amax", dict(target=dict(body_amax=(-1.0, 0.0, 0.0)))),
    ("target.body_hold", dict(target=dict(body_hold=0.0))),
    ("disturbance.rand_amp", dict(disturbance=dict(rand_amp=-0.1))),
]


@pytest.mark.parametrize("field,change", BAD, ids=[f"{f}-{i}" for i, (f, _) in enumerate(BAD)])
def test_invalid_value_names_the_field(field, change):
    msg = check_error(with_(base(), **change), field)
    if field == "r0":
        assert "eps(0)" in msg and "-a < eps(0) < b" in msg


NAN = [("K1", dict(gains=dict(K1=np.nan))), ("K2", dict(gains=dict(K2=np.inf))),
       ("b", dict(bounds=dict(b=np.nan))), ("V_d", dict(bounds=dict(V_d=np.nan))),
       ("p_P0", dict(init=dict(p_P0=(0.0, np.nan, 15.0)))), ("gamma_P0", dict(init=dict(gamma_P0=np.nan))),
       ("target.sin_amp", dict(target=dict(sin_amp=(0.0, np.nan, 0.0)))),
       ("target.V_T0", dict(target=dict(V_T0=np.inf))),
       ("disturbance.amp", dict(disturbance=dict(amp=np.nan))),
       ("a_lat_max", dict(limits=dict(a_lat_max=np.nan)))]


@pytest.mark.parametrize("field,change", NAN, ids=[f for f, _ in NAN])
def test_nan_and_inf_name_the_field(field, change):
    check_error(with_(base(), **change), field, match="finite")


def test_inf_limits_are_allowed():
    validation.validate(with_(base(), limits=dict(a_lat_max=np.inf, a_r_max=np.inf)), CFG, warn=False)


def test_guidance_period_steps_leaf_must_be_positive():
    check_error(base().replace(guidance_period_steps=0), "guidance_period_steps")


@pytest.mark.parametrize("dt", [0.0, -0.01, math.nan, math.inf])
def test_nonpositive_or_nonfinite_dt(dt):
    check_error(base(), "dt", cfg=SimConfig(dt=dt, n_steps=10))


@pytest.mark.parametrize("cfg,field", [
    (SimConfig(dt=0.01, n_steps=0), "tf"),
    (SimConfig(integrator="heun"), "integrator"),
    (SimConfig(law="printed"), "law"),
    (SimConfig(save_stride=0), "save_stride"),
    (SimConfig(ss_fraction=0.0), "ss_fraction"),
    (SimConfig(ss_fraction=1.5), "ss_fraction"),
])
def test_invalid_config(cfg, field):
    check_error(base(), field, cfg=cfg)


def test_random_parts_need_random_inputs():
    p = with_(base(), target=dict(body_amax=(1.0, 1.0, 1.0)))
    check_error(p, "random_inputs")
    validation.validate(p, SimConfig(random_inputs=True), warn=False)


def test_guidance_dt_must_be_a_multiple_of_dt():
    gps = validation.guidance_period_steps
    assert gps(None, 0.01) == 1 and gps(0.0, 0.01) == 1
    assert gps(0.05, 0.01) == 5 and gps(0.03, 0.01) == 3 and gps(0.01, 0.01) == 1
    for bad in (0.025, 0.005, 0.0149):
        with pytest.raises(InputError, match=r"^guidance_dt:.*multiple of dt"):
            gps(bad, 0.01)
    for bad in (-0.05, math.nan, math.inf):
        with pytest.raises(InputError, match=r"^guidance_dt:"):
            gps(bad, 0.01)


def test_unknown_scenario_and_plant_are_named():
    with pytest.raises(ValueError, match=r"^scenario:.*'XT'.*ST, CVT, MT"):
        scenarios.paper_scenario("XT")
    with pytest.raises(ValueError, match=r"^scenario:"):
        scenarios.paper_bounds("st")
    with pytest.raises(ValueError, match=r"^plant:.*kinematic, uncertain"):
        scenarios.paper_scenario("ST", "rigid")


def test_input_error_is_a_value_error():
    assert issubclass(InputError, ValueError)


# --------------------------------------------------------------------------- warnings


def test_k2_below_sufficient_condition_warns_not_errors():
    # |a_max^r| + |a_max^γ| + |a_max^χ| = 45 (+ the P-Uncertain ‖d‖ = √3) > K2 = 30
    # (a body-frame maneuver leaves the target speed unbounded, so V_d also warns: theory.target_speed_bound)
    p = with_(base(), target=dict(body_amax=(15.0, 15.0, 15.0)))

    def messages(q):
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            validation.validate(q, SimConfig(random_inputs=True))
        assert all(issubclass(w.category, GuaranteeWarning) for w in rec)
        return [str(w.message) for w in rec]

    assert any(m.startswith("K2:") for m in messages(p))
    # with K2 above the bound, no K2 warning
    assert not any(m.startswith("K2:") for m in messages(with_(p, gains=dict(K2=60.0))))


def test_vd_not_above_target_speed_warns_not_errors():
    p = with_(base(), bounds=dict(V_d=2.0))            # CVT target flies at 2 m/s
    with pytest.warns(GuaranteeWarning, match=r"^V_d:"):
        validation.validate(p, CFG)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validation.validate(with_(p, bounds=dict(V_d=2.5)), CFG)


def test_warn_false_suppresses_warnings():
    p = with_(base(), bounds=dict(V_d=2.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validation.validate(p, CFG, warn=False)


# --------------------------------------------------------------------------- batches


def batch(plist):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *plist)


@pytest.mark.parametrize("field,change", [
    ("K1", dict(gains=dict(K1=-1.0))),
    ("w2", dict(gains=dict(w2=0.0))),
    ("K1", dict(gains=dict(K1=np.nan))),
    ("a", dict(bounds=dict(a=9.0))),
    ("r0", dict(init=dict(r0=40.0))),
    ("target.body_amax", dict(target=dict(body_amax=(0.0, -2.0, 0.0)))),
])
def test_batched_error_names_the_index(field, change):
    plist = [base() for _ in range(5)]
    plist[3] = with_(plist[3], **change)
    msg = check_error(batch(plist), field)
    assert "index (3" in msg, msg
    validation.validate(batch([base() for _ in range(5)]), CFG, warn=False)


def test_batched_warning_covers_every_engagement():
    plist = [base() for _ in range(4)]
    plist[2] = with_(plist[2], bounds=dict(V_d=1.5))
    with pytest.warns(GuaranteeWarning, match=r"^V_d:"):
        validation.validate(batch(plist), CFG)


# ---------------------------------------------------------------- overflow-safe step counts, memory

@pytest.mark.parametrize("tf,dt,match", [
    (1e308, 0.01, "more than 10000000 steps"),
    (100.0, 1e-300, "more than 10000000 steps"),
    (1e5 + 1.0, 0.01, "more than 10000000 steps"),
    (0.004, 0.01, "shorter than one step"),
    (math.inf, 0.01, "finite number > 0"),
    (1.0, math.nan, "finite number > 0"),
    (1.0, -0.01, "finite number > 0"),
])
def test_n_steps_refuses_overflow_and_empty(tf, dt, match):
    with pytest.raises(InputError, match=match):
        validation.n_steps(tf, dt)


def test_n_steps_at_the_limit():
    assert validation.n_steps(1e5, 0.01) == validation.MAX_STEPS
    assert validation.n_steps(0.006, 0.01) == 1
    with pytest.raises(InputError, match=r"^tf: gives 10000001 steps"):
        validation.validate_config(SimConfig(dt=0.01, n_steps=validation.MAX_STEPS + 1))


@pytest.mark.parametrize("gdt", [1e308, math.inf, 0.01 * (validation.MAX_STEPS + 1)])
def test_guidance_period_overflow_is_refused(gdt):
    with pytest.raises(InputError, match=r"^guidance_dt: .*(more than|out of range)"):
        validation.guidance_period_steps(gdt, 0.01)


def test_memory_check_names_the_figures(monkeypatch):
    from jaxguide.sim import errors  # the JAX-free home of check_memory

    monkeypatch.setattr(errors, "available_memory", lambda: 2**30)
    validation.check_memory("--batch", 2**29, "a batch", "less")
    with pytest.raises(InputError, match=r"^--batch: a batch needs about 2 GiB, more than the "
                                         r"1 GiB of memory available; allowed: less$"):
        validation.check_memory("--batch", 2**31, "a batch", "less")
    assert validation.available_memory() is None or validation.available_memory() > 0
