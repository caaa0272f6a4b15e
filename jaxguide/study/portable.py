"""Study values computed the same on every machine: no CPU-dispatched transcendental.

NumPy picks a SIMD kernel for ``log``, ``exp``, ``power`` … by the CPU it runs
on (AVX-512 on an Intel Xeon, AVX2 on an AMD EPYC) and the kernels differ in
the last bit; SciPy's distribution functions are built on those ufuncs.  A
study file must give the same grid values and the same dispersion draws
everywhere (its fingerprint, ``--resume`` and Dask workers rely on it), so the
path from the TOML to the engagement table's inputs uses only what IEEE 754
rounds exactly — ``+ − × ÷``, ``sqrt``, ``frexp`` — or exact decimal
arithmetic:

* :func:`linear_values`, :func:`geometric_values`: grid axes, each value
  correctly rounded from its exact definition (``fractions``, ``decimal``);
* :func:`normal_cdf`: Φ at a few scalars (truncation masses), in ``decimal``;
* :func:`normal_ppf`: Φ⁻¹ on arrays (Wichura's AS 241, relative error ~1e-16)
  with :func:`log`, a logarithm from arithmetic only;
* :func:`normal_cdf_array`: Φ on arrays (a series near 0, Laplace's continued
  fraction in the tails) with :func:`exp`, an exponential from arithmetic only.
"""

from __future__ import annotations

import decimal
from fractions import Fraction

import numpy as np

#: Decimal digits the grid values are computed with before the one final rounding.
_GRID_DIGITS = 30


def linear_values(lo: float, hi: float, n: int) -> np.ndarray:
    """``lo + k (hi − lo) / (n − 1)`` for k = 0 … n−1, each correctly rounded to float64.

    ``n = 1`` gives ``[lo]`` (as ``np.linspace``).
    """
    if n == 1:
        return np.array([lo], dtype=np.float64)
    a, step = Fraction(lo), (Fraction(hi) - Fraction(lo)) / (n - 1)
    return np.array([float(a + k * step) for k in range(n)], dtype=np.float64)


def geometric_values(lo: float, hi: float, n: int) -> np.ndarray:
    """``lo (hi / lo)^(k / (n − 1))`` for k = 0 … n−1 (``lo, hi > 0``), correctly rounded.

    Computed in ``decimal`` (whose ``ln`` and ``exp`` are correctly rounded) with
    30 digits and again with 60, each rounded once to float64; a value on which
    the two disagree (a near-tie in the last bit) is decided with more digits.
    The ends are ``lo`` and ``hi`` exactly.
    """
    if n == 1:
        return np.array([lo], dtype=np.float64)
    ks = list(range(n))
    out = _geometric(lo, hi, ks, n - 1, _GRID_DIGITS)
    check = _geometric(lo, hi, ks, n - 1, 2 * _GRID_DIGITS)
    digits = 4 * _GRID_DIGITS
    while out != check:
        ties = [k for k in ks if out[k] != check[k]]
        for k, v in zip(ties, _geometric(lo, hi, ties, n - 1, digits)):
            out[k] = check[k] = v
        digits *= 2
    out[0], out[-1] = lo, hi
    return np.array(out, dtype=np.float64)


def _geometric(lo: float, hi: float, ks: list[int], m: int, digits: int) -> list[float]:
    with decimal.localcontext(decimal.Context(prec=digits)):
        start = decimal.Decimal(lo)
        step = (decimal.Decimal(hi) / start).ln() / m
        return [float(start * (step * k).exp()) for k in ks]


# --------------------------------------------------------------------------- Φ at scalars


def _decimal_pi() -> decimal.Decimal:
    """π to the current context's precision (Machin: 16 atan(1/5) − 4 atan(1/239))."""
    def atan_inv(x: int) -> decimal.Decimal:
        total, term, n, x2 = decimal.Decimal(0), decimal.Decimal(1) / x, 1, x * x
        while term > tiny:
            total += term / n if (n // 2) % 2 == 0 else -term / n
            term /= x2
            n += 2
        return total
    with decimal.localcontext() as ctx:
        ctx.prec += 5
        tiny = decimal.Decimal(10) ** -ctx.prec
        pi = 16 * atan_inv(5) - 4 * atan_inv(239)
    return +pi


def normal_cdf(x: float) -> float:
    """Φ(x), the standard normal CDF, correctly rounded but for a near tie (``decimal``).

    Series Φ(x) = 1/2 + φ(x) Σ x^(2n+1) / (2n+1)!!, all terms of one sign; for
    x < 0 the digits lost to the cancellation with 1/2 (about 0.22 x²) are added
    to the precision.  Beyond x = 9 (resp. −40) Φ rounds to 1 (resp. 0).
    """
    x = float(x)
    if x != x:
        return float("nan")
    if x >= 9.0:
        return 1.0
    if x <= -40.0:
        return 0.0
    with decimal.localcontext(decimal.Context(prec=40 + int(0.22 * x * x))):
        d = decimal.Decimal(x)
        x2, term, total, n = d * d, d, d, 1
        while abs(term) > abs(total) * decimal.Decimal(10) ** (-decimal.getcontext().prec):
            n += 2
            term = term * x2 / n
            total += term
        phi = (-x2 / 2).exp() / (2 * _decimal_pi()).sqrt()
        return float(decimal.Decimal("0.5") + phi * total)


# --------------------------------------------------------------------------- Φ⁻¹ on arrays

_LN2_HI = 6.93147180369123816490e-01     # ln 2 = _LN2_HI + _LN2_LO, _LN2_HI with 32 bits
_LN2_LO = 1.90821492927058770002e-10
_SQRT_HALF = 0.7071067811865476


def log(x: np.ndarray) -> np.ndarray:
    """Natural logarithm of positive finite x from IEEE arithmetic only (≤ 2 ulp).

    x = m 2^e with m in [√½, √2); ln m = 2 atanh(s), s = (m − 1) / (m + 1),
    |s| ≤ 0.172, by its odd series to s^27 (the next term is below 1e-19 s).
    """
    m, e = np.frexp(np.asarray(x, dtype=np.float64))
    low = m < _SQRT_HALF
    m = np.where(low, 2.0 * m, m)
    e = (e - low).astype(np.float64)
    s = (m - 1.0) / (m + 1.0)
    s2 = s * s
    series = np.zeros_like(s)
    for k in range(27, 1, -2):          # Horner in s²: 1/3 + s²/5 + … + s²⁴/27
        series = series * s2 + 1.0 / k
    log_m = 2.0 * s + 2.0 * s * s2 * series
    return e * _LN2_HI + (log_m + e * _LN2_LO)


# Wichura (1988), Algorithm AS 241 (PPND16): Φ⁻¹ with relative error ~1e-16.
_A = (3.3871328727963666080e0, 1.3314166789178437745e+2, 1.9715909503065514427e+3,
      1.3731693765509461125e+4, 4.5921953931549871457e+4, 6.7265770927008700853e+4,
      3.3430575583588128105e+4, 2.5090809287301226727e+3)
_B = (1.0, 4.2313330701600911252e+1, 6.8718700749205790830e+2, 5.3941960214247511077e+3,
      2.1213794301586595867e+4, 3.9307895800092710610e+4, 2.8729085735721942674e+4,
      5.2264952788528545610e+3)
_C = (1.42343711074968357734e0, 4.63033784615654529590e0, 5.76949722146069140550e0,
      3.64784832476320460504e0, 1.27045825245236838258e0, 2.41780725177450611770e-1,
      2.27238449892691845833e-2, 7.74545014278341407640e-4)
_D = (1.0, 2.05319162663775882187e0, 1.67638483018380384940e0, 6.89767334985100004550e-1,
      1.48103976427480074590e-1, 1.51986665636164571966e-2, 5.47593808499534494600e-4,
      1.05075007164441684324e-9)
_E = (6.65790464350110377720e0, 5.46378491116411436990e0, 1.78482653991729133580e0,
      2.96560571828504891230e-1, 2.65321895265761230930e-2, 1.24266094738807843860e-3,
      2.71155556874348757815e-5, 2.01033439929228813265e-7)
_F = (1.0, 5.99832206555887937690e-1, 1.36929880922735805310e-1, 1.48753612908506148525e-2,
      7.86869131145613259100e-4, 1.84631831751005468180e-5, 1.42151175831644588870e-7,
      2.04426310338993978564e-15)


def _ratio(num: tuple, den: tuple, r: np.ndarray) -> np.ndarray:
    """num(r) / den(r), both polynomials by Horner (coefficients lowest order first)."""
    p, q = np.full_like(r, num[-1]), np.full_like(r, den[-1])
    for a, b in zip(num[-2::-1], den[-2::-1]):
        p, q = p * r + a, q * r + b
    return p / q


def normal_ppf(p: np.ndarray) -> np.ndarray:
    """Φ⁻¹(p) for p in (0, 1), from arithmetic, ``sqrt`` and :func:`log` (AS 241)."""
    p = np.asarray(p, dtype=np.float64)
    q = p - 0.5
    central = np.abs(q) <= 0.425
    r_c = 0.180625 - q * q
    z_central = q * _ratio(_A, _B, r_c)
    tail = np.where(q < 0.0, p, 1.0 - p)
    r = np.sqrt(-log(np.where(central, 0.5, tail)))
    z_tail = np.where(r <= 5.0, _ratio(_C, _D, r - 1.6), _ratio(_E, _F, r - 5.0))
    return np.where(central, z_central, np.where(q < 0.0, -z_tail, z_tail))


def truncated_normal_ppf(u: np.ndarray, mean: float, std: float, low: float,
                         high: float) -> np.ndarray:
    """The inverse CDF of normal(mean, std) truncated to [low, high] (ends may be ±inf).

    x = mean + std Φ⁻¹(Φ(α) + u (Φ(β) − Φ(α))) with α, β the standardized ends;
    a truncation wholly above the mean is mirrored so that the probabilities
    stay small (precise) in the tail.
    """
    u = np.asarray(u, dtype=np.float64)
    alpha, beta = (low - mean) / std, (high - mean) / std
    mirrored = alpha > 0.0
    if mirrored:
        alpha, beta, u = -beta, -alpha, 1.0 - u
    lo_p, hi_p = normal_cdf(alpha), normal_cdf(beta)
    z = normal_ppf(lo_p + u * (hi_p - lo_p))
    return mean + std * (-z if mirrored else z)


# --------------------------------------------------------------------------- Φ on arrays

_INV_LN2 = 1.4426950408889634
_INV_SQRT_2PI = 0.3989422804014327
#: Below this |z| Φ is summed as a series, above it as a continued fraction (both converge
#: to ~1e-16 within the fixed number of terms below on their side of it).
_CDF_SPLIT = 2.5
_SERIES_TERMS = 60
_FRACTION_TERMS = 120


def exp(x: np.ndarray) -> np.ndarray:
    """e^x for finite x ≤ 709 from IEEE arithmetic only (relative error ~2e-16).

    x = k ln 2 + r with |r| ≤ ln 2 / 2 (ln 2 split in two so k ln 2 is exact);
    e^r by its Taylor series to r^17 (the next term is below 1e-22), scaled
    by 2^k with ``ldexp`` (exact).
    """
    x = np.asarray(x, dtype=np.float64)
    k = np.rint(x * _INV_LN2)
    r = (x - k * _LN2_HI) - k * _LN2_LO
    series = np.ones_like(r)
    for n in range(17, 0, -1):          # Horner: 1 + r (1 + r/2 (1 + r/3 (…)))
        series = 1.0 + series * r / n
    return np.ldexp(series, k.astype(np.int64))


def _gauss_density(x: np.ndarray) -> np.ndarray:
    """φ(x) = e^(−x²/2) / √(2π) for x ≥ 0; x² split as h² + (x − h)(x + h) with h the
    upper bits of x (h² exact), so the exponent's rounding does not grow with x."""
    h = np.floor(x * 2.0**20) / 2.0**20
    return _INV_SQRT_2PI * exp(-0.5 * h * h) * exp(-0.5 * (x - h) * (x + h))


def normal_cdf_array(z: np.ndarray) -> np.ndarray:
    """Φ(z), the standard normal CDF, on arrays from arithmetic and :func:`exp` only.

    With x = |z| and Q(x) = 1 − Φ(x) = Φ(−x): for x < 2.5 the series
    Q = 1/2 − φ(x) Σ x^(2n+1) / (2n+1)!! (all terms positive); above, Laplace's
    continued fraction Q = φ(x) / (x + 1/(x + 2/(x + 3/(x + …)))), evaluated
    from its 120th term back (precise relative to Q in the lower tail).  Then
    Φ(z) = Q(x) for z < 0 and 1 − Q(x) otherwise.  Absolute error ~1e-16.
    """
    z = np.asarray(z, dtype=np.float64)
    # Φ(−40) is below the smallest subnormal; NaN is put back at the end
    x = np.where(np.isnan(z), 0.0, np.minimum(np.abs(z), 40.0))
    phi = _gauss_density(x)
    near = np.where(x < _CDF_SPLIT, x, 0.0)
    x2, term, total = near * near, near.copy(), near.copy()
    for n in range(3, 2 * _SERIES_TERMS + 3, 2):
        term = term * x2 / n
        total = total + term
    far = np.where(x < _CDF_SPLIT, _CDF_SPLIT, x)
    t = far.copy()
    for k in range(_FRACTION_TERMS, 0, -1):
        t = far + k / t
    q = np.where(x < _CDF_SPLIT, 0.5 - phi * total, phi / t)
    out = np.where(z < 0.0, q, 1.0 - q)
    return np.where(np.isnan(z), np.nan, out)
