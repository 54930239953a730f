"""Distribution functions in numpy and :mod:`math` alone: incomplete gamma and beta functions and
their inverses, and the chi-square, normal, Student t and binomial tails built on them.

Every function takes scalars or arrays, broadcasts them, and returns a ``numpy.float64`` for
scalar input and an array otherwise, like the ``scipy.special`` ufuncs it stands in for. Edge
values follow scipy: NaN in gives NaN out, and arguments outside the domain give NaN.

Notation: ``P(a, x) = gamma(a, x) / Gamma(a)`` and ``Q(a, x) = 1 - P(a, x)`` are the regularised
lower and upper incomplete gamma functions, ``I_x(a, b)`` the regularised incomplete beta
function. The smaller of two complementary tails is always computed directly (never as one minus
the other), so each is accurate relative to itself far out in its tail.

References
----------
.. [NR] Press, Teukolsky, Vetterling, Flannery, *Numerical Recipes*, 3rd ed., Cambridge 2007,
   sections 6.2 (incomplete gamma: series and continued fraction) and 6.4 (incomplete beta),
   5.2 (modified Lentz evaluation of continued fractions).
.. [T79] Temme, N. M., "The asymptotic expansion of the incomplete gamma functions",
   SIAM J. Math. Anal. 10 (1979) 757-766; DLMF 8.12 (https://dlmf.nist.gov/8.12).
.. [W88] Wichura, M. J., "Algorithm AS 241: The percentage points of the normal distribution",
   Applied Statistics 37 (1988) 477-484.
.. [WH31] Wilson, E. B., Hilferty, M. M., "The distribution of chi-square", PNAS 17 (1931) 684-688.
"""

# Why this module exists: `ekf-audit check` has a budget of about 0.6 s for a 100 MB log, end to
# end, and importing scipy.special alone costs 0.11-0.17 s and 24 MB of RSS (it drags in
# scipy._lib._array_api, numpy.testing, numpy.f2py, ...). The audit needs a dozen distribution
# functions, so they are written here with numpy and math only. scipy stays a test dependency:
# tests/test_distributions.py checks every function here against scipy.special / scipy.stats.

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["gammainc", "gammaincc", "gammaincinv", "gammainccinv", "chi2_cdf", "chi2_sf", "chi2_ppf",
           "chi2_isf", "norm_cdf", "norm_sf", "norm_ppf", "betainc", "t_cdf", "t_ppf", "binom_sf"]

_EPS = 2.220446049250313e-16      # double precision machine epsilon
_CF_EPS = 3e-16                   # convergence of a continued fraction: |delta - 1| within ~1 ulp
_TINY = 1e-300                    # Lentz's guard against a zero denominator
_MAXIT = 100_000                  # iterations of a series or continued fraction (never reached)
_SQRT1_2 = 0.7071067811865476
_LOG_2PI = 1.8378770664093453

_ERF = np.frompyfunc(math.erf, 1, 1)
_ERFC = np.frompyfunc(math.erfc, 1, 1)
_LGAMMA = np.frompyfunc(math.lgamma, 1, 1)


def _erf(x):
    return np.asarray(_ERF(x), dtype=float)


def _erfc(x):
    return np.asarray(_ERFC(x), dtype=float)


def _lgamma(x):
    """log Gamma(x) for positive x (math.lgamma element by element)."""
    return np.asarray(_LGAMMA(x), dtype=float)


def _args(*values):
    """Broadcast to float arrays; the common shape and a flat copy of each."""
    arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in values))
    return arrays[0].shape, [np.ravel(v) for v in arrays]


def _result(flat, shape):
    """The flat result in the broadcast shape; a numpy scalar for scalar input."""
    return flat.reshape(shape)[()]


def _iterate(kernel, *arrays):
    """Run an iterative kernel on 1-D arrays. A single element runs on Python floats: numpy's
    per-call overhead would dominate a loop of hundreds of scalar steps."""
    if arrays[0].size == 1:
        return np.array([kernel(*(float(v[0]) for v in arrays), vec=False)])
    with np.errstate(all="ignore"):     # elements already converged may run into inf / NaN
        return kernel(*arrays, vec=True)


def _all(cond, vec):
    return cond.all() if vec else cond


def _advance(h, factor, done, converged, vec):
    """``h * factor`` where not yet converged, and the convergence flags so far: an array's
    elements converge at different steps, and a continued fraction that terminates (a zero
    partial numerator) must not be carried on past that point."""
    if vec:
        return np.where(done, h, h * factor), done | converged
    return h * factor, converged


def _floor_tiny(v, vec):
    """Lentz's guard: a denominator that is exactly or nearly zero is replaced by a tiny number."""
    if vec:
        return np.where(abs(v) < _TINY, _TINY, v)
    return _TINY if abs(v) < _TINY else v


def _log1pmx(t):
    """``log(1 + t) - t`` without cancellation for small ``|t|``.

    With ``s = t / (2 + t)``, ``log(1 + t) = 2 atanh(s) = 2 (s + s^3/3 + s^5/5 + ...)`` and
    ``t - 2 s = s t``, so ``log(1 + t) - t = s (2 s^2 (1/3 + s^2/5 + s^4/7 + ...) - t)``: no
    cancellation, and for ``|t| < 0.25`` (``s^2 < 0.021``) twelve terms reach full precision.
    """
    t = np.asarray(t, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.log1p(t) - t
    small = np.abs(t) < 0.25
    if small.any():
        out[small] = _log1pmx_small(t[small])
    return out


def _log1pmx_small(t):
    """The series of :func:`_log1pmx`, for ``|t| < 0.25`` (floats or arrays)."""
    s = t / (2.0 + t)
    s2 = s * s
    series = 0.0
    for k in range(12, 0, -1):              # 1/3 + s2/5 + ... + s2^11/25, by Horner
        series = series * s2 + 1.0 / (2 * k + 1)
    return s * (2.0 * s2 * series - t)


def _log_ratio_m1(x, x0, t=None):
    """``log(x / x0) - t`` with ``t = (x - x0) / x0`` (which the caller may pass, computed more
    accurately than from ``x``): :func:`_log1pmx` of ``t`` near 1, and ``log(x / x0)`` computed
    directly (not as ``log1p`` of a rounded ``-1 + x / x0``) far from it."""
    if t is None:
        t = (x - x0) / x0
    near = np.abs(t) < 0.5
    out = np.empty_like(t)
    out[near] = _log1pmx(t[near])
    far = ~near
    with np.errstate(divide="ignore"):
        out[far] = np.log(x[far] / x0[far]) - t[far]
    return out


def _lgstar(a):
    """``log Gamma*(a)``, where ``Gamma(a) = sqrt(2 pi / a) (a / e)^a Gamma*(a)`` (Stirling's series
    ``sum B_2n / (2n (2n - 1) a^(2n-1))``, eight terms; accurate to 1e-17 for ``a >= 10``)."""
    r = 1.0 / a
    r2 = r * r
    return r * (1 / 12 + r2 * (-1 / 360 + r2 * (1 / 1260 + r2 * (-1 / 1680 + r2 * (
        1 / 1188 + r2 * (-691 / 360360 + r2 * (1 / 156 + r2 * (-3617 / 122400))))))))


# ---------------------------------------------------------------------------------------------
# incomplete gamma function
# ---------------------------------------------------------------------------------------------

def _gamma_logfac(a, x):
    """``log(x^a e^-x / Gamma(a))`` for positive ``a``, ``x`` (1-D arrays).

    Small ``a`` directly; ``a >= 10`` as ``a log1pmx((x - a) / a) + log(a / 2 pi) / 2 - log Gamma*(a)``
    (the same quantity with the large terms ``a log x``, ``x`` and ``log Gamma(a)`` cancelled
    analytically, so it stays accurate for ``a`` of 1e5 and beyond).
    """
    out = np.empty_like(a)
    small = a < 10.0
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        if small.any():
            asm, xsm = a[small], x[small]
            out[small] = asm * np.log(xsm) - xsm - _lgamma(asm)
        big = ~small
        if big.any():
            ab = a[big]
            out[big] = ab * _log_ratio_m1(x[big], ab) + 0.5 * np.log(ab / (2 * math.pi)) - _lgstar(ab)
    return out


def _gamma_series(a, x, vec):
    """``sum_{n>=0} x^n / (a (a+1) ... (a+n))``, so that ``P(a, x) = x^a e^-x / Gamma(a) * sum`` ([NR] 6.2.5)."""
    term = total = 1.0 / a
    ap = a
    for _ in range(_MAXIT):
        ap = ap + 1.0
        term = term * x / ap
        total = total + term
        if _all(term <= total * _EPS, vec):
            break
    return total


def _gamma_cf(a, x, vec):
    """The continued fraction ``1/(x+1-a- 1(1-a)/(x+3-a- 2(2-a)/(x+5-a- ...)))`` by modified Lentz,
    so that ``Q(a, x) = x^a e^-x / Gamma(a) * cf`` ([NR] 6.2.7)."""
    b = x + 1.0 - a
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    done = False
    for i in range(1, _MAXIT):
        an = -i * (i - a)
        b = b + 2.0
        d = 1.0 / _floor_tiny(an * d + b, vec)
        c = _floor_tiny(b + an / c, vec)
        delta = d * c
        h, done = _advance(h, delta, done, abs(delta - 1.0) <= _CF_EPS, vec)
        if _all(done, vec):
            break
    return h


def _temme_coefficients(kmax=25, nmax=25):
    """Taylor coefficients ``d[k][n]`` of Temme's ``c_k(eta) = sum_n d[k][n] eta^n`` (DLMF 8.12.9-11).

    ``lambda = x / a = 1 + mu(eta)`` inverts ``eta^2 / 2 = lambda - 1 - log(lambda)``; from
    ``eta (1 + mu) = mu mu'`` the coefficients of ``mu = sum m_n eta^n`` follow as
    ``(n+1) m_n = m_(n-1) - sum_{i=2}^{n-1} i m_i m_(n+1-i)`` (``m_1 = 1``). Then
    ``c_0 = 1/mu - 1/eta`` and ``c_k = c_(k-1)' / eta + (-1)^k g_k / mu``, whose Taylor
    coefficients satisfy ``d[k][n] = -d[k-1][1] d[0][n] + (n+2) d[k-1][n+2]`` (``g_k``, the Stirling
    coefficients, being fixed by the regularity of ``c_k`` at 0: ``(-1)^k g_k = -d[k-1][1]``).
    Computed once in double precision (0.6 ms); the coefficients that matter (small ``k``) come out
    to 1e-12 relative or better, those of large ``k`` are divided by ``a^k`` with ``a > 20``.
    """
    length = nmax + 2 * kmax + 2
    m = [0.0] * (length + 2)
    m[1] = 1.0
    for n in range(2, length + 2):
        s = m[n - 1]
        for i in range(2, n):
            s -= m[i] * (n + 1 - i) * m[n + 1 - i]
        m[n] = s / (n + 1)
    b = [1.0] + [0.0] * length                  # 1 / (1 + sum_{j>=1} m_(j+1) eta^j)
    for n in range(1, length + 1):
        b[n] = -sum(m[j + 1] * b[n - j] for j in range(1, n + 1))
    rows = [b[1:length]]                        # c_0 = 1/mu - 1/eta = sum_n b_(n+1) eta^n
    for _ in range(1, kmax):
        prev = rows[-1]
        rows.append([-prev[1] * rows[0][n] + (n + 2) * prev[n + 2] for n in range(len(prev) - 2)])
    return np.array([row[:nmax] for row in rows])


_TEMME = []                                     # the (25, 25) table, made on first use
_POW25 = np.arange(25.0)


def _gamma_temme(a, x):
    """P and Q by Temme's uniform asymptotic expansion ([T79], DLMF 8.12.3-8.12.9), for large ``a``:

    ``Q(a, x) = erfc(eta sqrt(a/2)) / 2 + R``, ``P(a, x) = erfc(-eta sqrt(a/2)) / 2 - R``,
    ``R = exp(-a eta^2 / 2) / sqrt(2 pi a) * sum_{k<25} c_k(eta) a^-k``, with
    ``eta = sign(x - a) sqrt(2 (lambda - 1 - log lambda))``, ``lambda = x / a``. Used for
    ``a > 20``, ``|x - a| < 0.3 a`` (as scipy's cephes ``igam`` does), where 25 terms of both the
    Taylor series of ``c_k`` and the sum over ``k`` are far below double precision.
    """
    sigma = (x - a) / a
    eta = np.sign(sigma) * np.sqrt(np.maximum(-2.0 * _log1pmx(sigma), 0.0))
    r = np.exp(-0.5 * a * eta * eta) / np.sqrt(2 * math.pi * a) * _temme_series(eta, a)
    z = eta * np.sqrt(0.5 * a)
    return 0.5 * _erfc(-z) - r, 0.5 * _erfc(z) + r


def _temme_series(eta, a):
    """``sum_{k<25} c_k(eta) a^-k`` of :func:`_gamma_temme` (1-D arrays, or 0-d)."""
    if not _TEMME:
        _TEMME.append(_temme_coefficients())
    ck = (np.asarray(eta)[..., None] ** _POW25) @ _TEMME[0].T         # c_k(eta), shape (m, 25)
    return (ck * (1.0 / np.asarray(a))[..., None] ** _POW25).sum(axis=-1)


def _gamma_interior(a, x, logs=False):
    """``P(a, x)`` and ``Q(a, x)`` for ``0 < a, x < inf`` (1-D arrays); with ``logs``, ``log P`` and
    ``log Q``, which do not underflow in the series and continued-fraction regions.

    Closed forms (not with ``logs``) for ``a = 1/2`` (chi-square with 1 dof, per-sample arrays):
    ``P = erf(sqrt x)``, ``Q = erfc(sqrt x)``, and ``a = 1``: ``P = -expm1(-x)``, ``Q = exp(-x)``.
    """
    p, q = np.empty_like(a), np.empty_like(a)
    rest = np.ones(a.shape, bool)
    if not logs:
        half, one = a == 0.5, a == 1.0
        if half.any():      # each tail from its own function, the other one as 1 - it (>= 1/2)
            r = np.sqrt(x[half])
            lower = r < 0.4769362762044699                       # P(1/2, x) < 1/2
            tail = np.where(lower, _erf(np.where(lower, r, 0.0)), _erfc(np.where(lower, np.inf, r)))
            p[half], q[half] = np.where(lower, tail, 1.0 - tail), np.where(lower, 1.0 - tail, tail)
        if one.any():
            xo = x[one]
            p[one], q[one] = -np.expm1(-xo), np.exp(-xo)
        rest = ~(half | one)
    temme = rest & (a > 20.0) & (np.abs(x - a) < 0.3 * a)
    if temme.any():
        pt, qt = _gamma_temme(a[temme], x[temme])
        if logs:
            with np.errstate(divide="ignore"):
                pt, qt = np.log(pt), np.log(qt)
        p[temme], q[temme] = pt, qt
    other = rest & ~temme
    if other.any():
        ao, xo = a[other], x[other]
        logfac = _gamma_logfac(ao, xo)
        lower = xo < ao + 1.0
        # log of the tail computed directly; with a prefactor below 1e-350 the tail is 0 (unless logs)
        logtail = np.full(ao.shape, -np.inf)
        run = logfac > -805.0 if not logs else np.ones(ao.shape, bool)
        series = lower & run
        if series.any():
            logtail[series] = logfac[series] + np.log(_iterate(_gamma_series, ao[series], xo[series]))
        cf = ~lower & run
        if cf.any():
            logtail[cf] = logfac[cf] + np.log(_iterate(_gamma_cf, ao[cf], xo[cf]))
        with np.errstate(under="ignore"):
            tail = np.exp(logtail)
        if logs:
            other_tail = np.log1p(-tail)
            p[other], q[other] = np.where(lower, logtail, other_tail), np.where(lower, other_tail, logtail)
        else:
            p[other], q[other] = np.where(lower, tail, 1.0 - tail), np.where(lower, 1.0 - tail, tail)
    return p, q


def _gamma_pq(a, x):
    """``P(a, x)`` and ``Q(a, x)`` on 1-D float arrays, with scipy's edge values."""
    p = np.full(a.shape, np.nan)
    q = np.full(a.shape, np.nan)
    with np.errstate(invalid="ignore"):
        valid = (a >= 0) & (x >= 0)
        lo = valid & (((x == 0) & (a > 0)) | ((a == np.inf) & (x < np.inf)))
        hi = valid & (((a == 0) & (x > 0)) | ((x == np.inf) & (a < np.inf)))
        interior = valid & (a > 0) & (x > 0) & (a < np.inf) & (x < np.inf)
    p[lo], q[lo] = 0.0, 1.0
    p[hi], q[hi] = 1.0, 0.0
    if interior.any():
        idx = np.flatnonzero(interior)
        p[idx], q[idx] = _gamma_interior(a[idx], x[idx])
    return p, q


# ---------------------------------------------------------------------------------------------
# scalar fast path
# ---------------------------------------------------------------------------------------------
# Why: the CLI's chi-square bands call chi2_ppf / chi2_isf with scalar (q, dof) a few dozen times
# per log, and on a single element the vectorised kernels above are all numpy per-call overhead
# (some 100 array operations per Newton step: 0.4-0.7 ms a call). The functions below run the same
# algorithms, step for step, on Python floats with math (0.002-0.08 ms); each is the twin of the
# vectorised kernel it names, which documents the method. They cover the interior of the domain:
# edge values, and the rare cases where math raises (log 0, exp overflow) where numpy's inf / NaN
# carry on, are left to the vectorised functions.


def _is_real_scalar(v):
    """A Python or numpy real number, or a 0-d real array."""
    return isinstance(v, (float, int, np.floating, np.integer)) or (
        isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "biuf")


def _scalar_path(fast):
    """Decorator: when every argument is a scalar (Python or numpy, or a 0-d array), return
    ``np.float64(fast(*floats))``; if ``fast`` raises ValueError (math's domain errors, and its own
    for edge values) or ArithmeticError (overflow, 1/0), the vectorised function answers."""
    def wrap(func):
        @functools.wraps(func)
        def call(*args, **kwargs):
            if not kwargs and all(_is_real_scalar(v) for v in args):
                try:
                    return np.float64(fast(*(float(v) for v in args)))
                except (ValueError, ArithmeticError):
                    pass
            return func(*args, **kwargs)
        call.scalar = fast
        return call
    return wrap


def _log_ratio_m1_scalar(x, x0, t):
    """:func:`_log_ratio_m1` (with :func:`_log1pmx`) of Python floats."""
    if abs(t) < 0.25:
        return _log1pmx_small(t)
    return math.log1p(t) - t if abs(t) < 0.5 else math.log(x / x0) - t


def _gamma_logfac_scalar(a, x):
    """:func:`_gamma_logfac` of Python floats."""
    if a < 10.0:
        return a * math.log(x) - x - math.lgamma(a)
    return a * _log_ratio_m1_scalar(x, a, (x - a) / a) + 0.5 * math.log(a / (2 * math.pi)) - _lgstar(a)


def _gamma_interior_scalar(a, x, logs=False):
    """:func:`_gamma_interior` of Python floats ``0 < a, x < inf``: ``(P, Q)``, or their logs."""
    if not logs and a == 0.5:
        r = math.sqrt(x)
        if r < 0.4769362762044699:
            p = math.erf(r)
            return p, 1.0 - p
        q = math.erfc(r)
        return 1.0 - q, q
    if not logs and a == 1.0:
        return -math.expm1(-x), math.exp(-x)
    if a > 20.0 and abs(x - a) < 0.3 * a:          # Temme, as _gamma_temme
        sigma = (x - a) / a
        eta = math.copysign(math.sqrt(max(-2.0 * _log_ratio_m1_scalar(x, a, sigma), 0.0)), sigma)
        r = math.exp(-0.5 * a * eta * eta) / math.sqrt(2 * math.pi * a) * float(_temme_series(eta, a))
        z = eta * math.sqrt(0.5 * a)
        p, q = 0.5 * math.erfc(-z) - r, 0.5 * math.erfc(z) + r
        return ((math.log(p) if p else -math.inf), (math.log(q) if q else -math.inf)) if logs else (p, q)
    logfac = _gamma_logfac_scalar(a, x)
    lower = x < a + 1.0
    logtail = -math.inf
    if logs or logfac > -805.0:
        logtail = logfac + math.log((_gamma_series if lower else _gamma_cf)(a, x, vec=False))
    if logs:
        other = math.log1p(-math.exp(logtail))
        return (logtail, other) if lower else (other, logtail)
    tail = math.exp(logtail)
    return (tail, 1.0 - tail) if lower else (1.0 - tail, tail)


def _gamma_scalar(a, x, upper):
    """``P(a, x)`` (``Q`` if ``upper``) of Python floats inside the domain."""
    if not (0.0 < a < math.inf and 0.0 < x < math.inf):
        raise ValueError("edge value")
    return _gamma_interior_scalar(a, x)[upper]


def _chernoff_lambda_scalar(c, upper):
    """:func:`_chernoff_lambda` of Python floats."""
    lam = 1.0 + c + math.sqrt(c * (c + 2.0)) if upper else max(1.0 - math.sqrt(2.0 * c), math.exp(-1.0 - c))
    if lam == 0.0:              # exp(-1 - c) underflowed: the vectorised steps are NaN and keep it
        return lam
    for _ in range(8):
        nxt = lam - (lam - 1.0 - math.log(lam) - c) / (1.0 - 1.0 / lam)
        lam = max(min(nxt, lam), 1.0) if upper else min(max(nxt, lam) if nxt > 0 else lam, 1.0)
    return lam


def _gamma_newton_scalar(a, t, upper):
    """:func:`_gamma_newton` of Python floats."""
    s = -1.0 if upper else 1.0
    logt = math.log(t)
    w = 1.0 - 1.0 / (9.0 * a) + s * _ndtri_scalar(t) / (3.0 * math.sqrt(a))
    x = a * max(w, 0.0) ** 3
    bound = a * _chernoff_lambda_scalar(-logt / a, upper)
    if not upper:
        bound = max(bound, math.exp((logt + math.lgamma(a + 1.0)) / a))
    elif a < 10.0:
        lg = math.lgamma(a)
        xf = max(-logt - lg, a + 1.0)
        for _ in range(4):
            xf = max(-logt - lg + (a - 1.0) * math.log(xf) - math.log1p(-(a - 1.0) / xf), a + 1.0)
        if xf > 2.0 * a + 5.0:
            x = xf
    x = min(x if x > 0 else bound, bound) if upper else max(x, bound)
    if not 0.0 < x < math.inf:
        return x
    for it in range(100):
        logtail = _gamma_interior_scalar(a, x, logs=True)[upper]
        step = -s * (logtail - logt) * math.exp(logtail - _gamma_logfac_scalar(a, x))
        if not math.isfinite(step):
            step = -0.5 * math.log(x / a)
        xn = x * math.exp(step)
        xn = min(xn, bound) if upper else max(xn, bound)
        if it and s * step < 0 and abs(step) < 1e-9:
            break
        x, xold = xn, x
        if abs(step) <= 1e-15 or xn == xold or not 0.0 < xn < math.inf:
            break
    return x


def _gamma_inv_scalar(a, y, upper):
    """:func:`_gamma_inv` of Python floats inside the domain."""
    if not (0.0 < a < math.inf and 0.0 < y < 1.0):
        raise ValueError("edge value")
    t = 1.0 - y if y > 0.5 else y
    up = (y > 0.5) != upper
    if a == 0.5:
        z = _ndtri_scalar(0.5 * t) if up else _ndtri_central(0.5 * t)
        return 0.5 * z * z
    if a == 1.0:
        return -math.log(t) if up else -math.log1p(-t)
    return _gamma_newton_scalar(a, t, up)


@_scalar_path(lambda a, x: _gamma_scalar(a, x, False))
def gammainc(a, x):
    r"""Regularised lower incomplete gamma function ``P(a, x)``, as ``scipy.special.gammainc``.

    .. math:: P(a, x) = \frac{1}{\Gamma(a)} \int_0^x t^{a-1} e^{-t}\, dt

    Algorithm: for ``x < a + 1`` the series ``P = x^a e^-x / Gamma(a) sum_n x^n / (a)_(n+1)``,
    otherwise ``P = 1 - Q`` with ``Q`` from the continued fraction ([NR] 6.2); for ``a > 20`` and
    ``|x - a| < 0.3 a``, where both converge slowly, Temme's uniform asymptotic expansion [T79].
    The prefactor ``x^a e^-x / Gamma(a)`` is formed with Stirling's series so that it keeps its
    relative accuracy for ``a`` of 1e5 and beyond. Relative error about 1e-15.

    Edge values as scipy: ``P(a, 0) = 0``, ``P(0, x > 0) = 1``, ``P(a, inf) = 1``; ``x < 0``,
    ``a < 0`` or NaN give NaN.

    >>> round(float(gammainc(1.0, 1.0)), 12)          # 1 - e^-1
    0.632120558829
    >>> gammainc([0.5, 2.0], [0.0, np.inf])
    array([0., 1.])
    """
    shape, (a, x) = _args(a, x)
    return _result(_gamma_pq(a, x)[0], shape)


@_scalar_path(lambda a, x: _gamma_scalar(a, x, True))
def gammaincc(a, x):
    r"""Regularised upper incomplete gamma function ``Q(a, x) = 1 - P(a, x)``, as ``scipy.special.gammaincc``.

    .. math:: Q(a, x) = \frac{1}{\Gamma(a)} \int_x^\infty t^{a-1} e^{-t}\, dt

    Same algorithm as :func:`gammainc`; for ``x >= a + 1`` ``Q`` comes directly from the modified
    Lentz continued fraction ``Q = x^a e^-x / Gamma(a) / (x+1-a- 1(1-a)/(x+3-a- ...))`` ([NR] 6.2.7),
    so far tails keep their relative accuracy down to the underflow threshold.

    >>> round(float(gammaincc(1.0, 30.0) / math.exp(-30.0)), 12)
    1.0
    >>> float(gammaincc(0.5, 0.0)), float(gammaincc(3.0, -1.0))
    (1.0, nan)
    """
    shape, (a, x) = _args(a, x)
    return _result(_gamma_pq(a, x)[1], shape)


def _chernoff_lambda(c, upper):
    """``lambda`` with ``lambda - 1 - log(lambda) = c`` (``c > 0``), above 1 where ``upper``, below otherwise.

    Newton's method on this convex function from the outer side, so every iterate is itself on the
    outer side: ``lambda - 1 - log(lambda) >= (lambda - 1)^2 / (2 max(lambda, 1))`` gives the start
    ``1 + c + sqrt(c (c + 2))`` above 1, and ``max(1 - sqrt(2c), exp(-1 - c))`` below.
    """
    with np.errstate(invalid="ignore"):
        lam = np.where(upper, 1.0 + c + np.sqrt(c * (c + 2.0)),
                       np.maximum(1.0 - np.sqrt(2.0 * c), np.exp(-1.0 - c)))
    for _ in range(8):
        with np.errstate(all="ignore"):
            nxt = lam - (lam - 1.0 - np.log(lam) - c) / (1.0 - 1.0 / lam)
        lam = np.where(upper, np.maximum(np.minimum(nxt, lam), 1.0),
                       np.minimum(np.where(nxt > 0, np.maximum(nxt, lam), lam), 1.0))
    return lam


def _gamma_newton(a, t, upper):
    """``x`` with ``P(a, x) = t`` (``Q(a, x) = t`` where ``upper``), ``0 < t <= 0.5``, ``0 < a < inf``.

    Newton's method on ``g(u) = log T(e^u) - log t`` in ``u = log x`` (applied multiplicatively to
    ``x`` so ``x`` keeps full precision), ``T`` the tail solved for, with ``log T`` evaluated in the
    log domain (no underflow far from the root). ``log P(a, e^u)`` and ``log Q(a, e^u)`` are concave
    in ``u`` for every ``a > 0`` (their slopes ``+-x f(x) / T`` are monotone), so Newton converges
    monotonically from the correct side (the left for ``P``, the right for ``Q``), where a first
    step from the wrong side lands. Safeguards keep it there: ``x >= (t Gamma(a+1))^(1/a)`` (from
    ``P <= x^a / Gamma(a+1)``) and Chernoff's bounds ``P, Q <= exp(-a (lambda - 1 - log lambda))``,
    ``lambda = x / a``, solved for ``= t`` (``_chernoff_lambda``). Start: Wilson-Hilferty [WH31],
    ``x = a (1 - 1/(9a) + z / (3 sqrt a))^3`` with ``z`` the normal quantile of ``P``; for small ``a``
    far in the upper tail, the fixed point of ``Q ~ x^(a-1) e^-x / (Gamma(a) (1 - (a-1)/x))``.
    """
    s = np.where(upper, -1.0, 1.0)              # sign of d log T / du
    logt = np.log(t)
    w = 1.0 - 1.0 / (9.0 * a) + s * _ndtri(t) / (3.0 * np.sqrt(a))
    x = a * np.maximum(w, 0.0) ** 3
    bound = a * _chernoff_lambda(-logt / a, upper)
    with np.errstate(over="ignore", under="ignore"):
        bound = np.where(upper, bound, np.maximum(bound, np.exp((logt + _lgamma(a + 1.0)) / a)))
    far = upper & (a < 10.0)
    if far.any():
        lg, la, ltf = _lgamma(a[far]), a[far], logt[far]
        xf = np.maximum(-ltf - lg, la + 1.0)
        for _ in range(4):
            xf = np.maximum(-ltf - lg + (la - 1.0) * np.log(xf) - np.log1p(-(la - 1.0) / xf), la + 1.0)
        use = xf > 2.0 * la + 5.0
        x[np.flatnonzero(far)[use]] = xf[use]
    x = np.where(upper, np.minimum(np.where(x > 0, x, bound), bound), np.maximum(x, bound))
    active = np.flatnonzero((x > 0) & (x < np.inf))
    for it in range(100):
        aa, xx, ss, up = a[active], x[active], s[active], upper[active]
        logp, logq = _gamma_interior(aa, xx, logs=True)
        logtail = np.where(up, logq, logp)
        with np.errstate(all="ignore"):
            step = -ss * (logtail - logt[active]) * np.exp(logtail - _gamma_logfac(aa, xx))
            # an underflowed tail (Temme's region only): half way to x = a in log x
            step = np.where(np.isfinite(step), step, -0.5 * np.log(xx / aa))
            xn = xx * np.exp(step)
        xn = np.where(up, np.minimum(xn, bound[active]), np.maximum(xn, bound[active]))
        # a tiny step away from the side Newton converges from is rounding noise at the root
        noise = (ss * step < 0) & (np.abs(step) < 1e-9) if it else np.zeros(step.shape, bool)
        x[active] = np.where(noise, xx, xn)
        done = noise | (np.abs(step) <= 1e-15) | (xn == xx) | ~(xn > 0) | ~(xn < np.inf)
        active = active[~done]
        if not active.size:
            break
    return x


def _gamma_inv(a, y, upper):
    """Solve ``P(a, x) = y`` (``Q(a, x) = y`` if ``upper``) on 1-D arrays, scipy's edge values."""
    x = np.full(a.shape, np.nan)
    with np.errstate(invalid="ignore"):
        ok = (a > 0) & (a < np.inf) & (y >= 0) & (y <= 1)
        flip = y > 0.5
    t = np.where(flip, 1.0 - y, y)                 # the smaller tail
    tail_upper = flip != upper
    x[ok & (t == 0) & tail_upper] = np.inf
    x[ok & (t == 0) & ~tail_upper] = 0.0
    idx = np.flatnonzero(ok & (t > 0))
    if not idx.size:
        return x
    ai, ti, up = a[idx], t[idx], tail_upper[idx]
    xi = np.empty_like(ai)
    half, one = ai == 0.5, ai == 1.0
    if half.any():          # Q(1/2, x) = erfc(sqrt x) = 2 Phi(-sqrt(2x)), P(1/2, x) = 2 Phi(sqrt(2x)) - 1
        th = 0.5 * ti[half]
        z = np.where(up[half], _ndtri(th), _ndtri_central(th))
        xi[half] = 0.5 * z * z
    if one.any():           # Q(1, x) = exp(-x)
        to = ti[one]
        xi[one] = np.where(up[one], -np.log(to), -np.log1p(-to))
    rest = np.flatnonzero(~(half | one))
    if rest.size > 8:       # window bands: thousands of windows, a handful of distinct sizes
        key, inverse = np.unique(ai[rest] + 1j * (ti[rest] * np.where(up[rest], -1.0, 1.0)), return_inverse=True)
        if key.size < rest.size // 2:
            xi[rest] = _gamma_newton(key.real.copy(), np.abs(key.imag), key.imag < 0)[inverse.reshape(-1)]
            rest = rest[:0]
    if rest.size:
        xi[rest] = _gamma_newton(ai[rest], ti[rest], up[rest])
    x[idx] = xi
    return x


@_scalar_path(lambda a, y: _gamma_inv_scalar(a, y, False))
def gammaincinv(a, y):
    r"""Inverse of :func:`gammainc` in ``x``: the ``x >= 0`` with ``P(a, x) = y``, as ``scipy.special.gammaincinv``.

    Algorithm: the smaller tail is solved (``P = y`` for ``y <= 1/2``, else ``Q = 1 - y``) by
    safeguarded Newton iteration on ``log(tail)`` in ``log x``, from a Wilson-Hilferty start,
    with bounds that keep the iteration monotone (see ``_gamma_newton``); 1 to 5 evaluations of
    ``P`` or ``Q``. Closed forms for ``a = 1/2`` (``x = Phi^-1(y/2 + 1/2)^2 / 2``) and ``a = 1``
    (``x = -log1p(-y)``). Accurate for ``y`` from 1e-300 to ``1 - 1e-16`` and ``a`` up to 1e5 and
    beyond; repeated ``(a, y)`` pairs (window bands) are solved once.
    ``y = 0`` gives 0, ``y = 1`` gives inf, ``y`` outside [0, 1] or ``a <= 0`` gives NaN.

    >>> x = gammaincinv(3.0, 0.25)
    >>> round(float(x), 10), round(float(gammainc(3.0, x)), 12)
    (1.7272994179, 0.25)
    >>> gammaincinv(2.0, [0.0, 1.0])
    array([ 0., inf])
    """
    shape, (a, y) = _args(a, y)
    return _result(_gamma_inv(a, y, upper=False), shape)


@_scalar_path(lambda a, y: _gamma_inv_scalar(a, y, True))
def gammainccinv(a, y):
    r"""Inverse of :func:`gammaincc` in ``x``: the ``x >= 0`` with ``Q(a, x) = y``, as ``scipy.special.gammainccinv``.

    Same algorithm as :func:`gammaincinv`. ``y = 0`` gives inf, ``y = 1`` gives 0.

    >>> round(float(gammainccinv(1.0, 1e-300)), 6)      # Q(1, x) = e^-x
    690.775528
    """
    shape, (a, y) = _args(a, y)
    return _result(_gamma_inv(a, y, upper=True), shape)


# ---------------------------------------------------------------------------------------------
# chi-square
# ---------------------------------------------------------------------------------------------

def _chi2_tails(x, k):
    shape, (x, k) = _args(x, k)
    with np.errstate(invalid="ignore"):
        p, q = _gamma_pq(0.5 * k, np.maximum(0.5 * x, 0.0))      # x < 0: P = 0, as scipy.stats
        bad = ~(k > 0)
    p[bad] = q[bad] = np.nan
    return shape, p, q


@_scalar_path(lambda x, k: _gamma_scalar(0.5 * k, 0.5 * x, False))
def chi2_cdf(x, k):
    r"""Chi-square CDF with ``k`` degrees of freedom, ``P(k/2, x/2)``, as ``scipy.stats.chi2.cdf``.

    .. math:: F_k(x) = P\left(\tfrac{k}{2}, \tfrac{x}{2}\right)

    ``x <= 0`` gives 0; ``k <= 0`` or NaN gives NaN.

    >>> round(float(chi2_cdf(3.841458820694124, 1)), 12)
    0.95
    """
    shape, p, _ = _chi2_tails(x, k)
    return _result(p, shape)


@_scalar_path(lambda x, k: _gamma_scalar(0.5 * k, 0.5 * x, True))
def chi2_sf(x, k):
    r"""Chi-square survival function ``1 - F_k(x) = Q(k/2, x/2)``, as ``scipy.stats.chi2.sf``.

    Computed directly (not as ``1 - cdf``), so it is accurate far into the tail.

    >>> f"{float(chi2_sf(1000.0, 3)):.10e}", float(chi2_sf(-1.0, 3))
    ('1.7994208765e-216', 1.0)
    """
    shape, _, q = _chi2_tails(x, k)
    return _result(q, shape)


@_scalar_path(lambda q, k: 2.0 * _gamma_inv_scalar(0.5 * k, q, False))
def chi2_ppf(q, k):
    r"""Chi-square quantile ``F_k^-1(q) = 2 P^-1(k/2, q)``, as ``scipy.stats.chi2.ppf``.

    ``q = 0`` gives 0, ``q = 1`` gives inf. Fast for large ``k`` (dof 1e4: Temme's expansion, a
    few Newton steps).

    >>> round(float(chi2_ppf(0.95, 1)), 10), round(float(chi2_ppf(0.5, 20000)), 6)
    (3.8414588207, 19999.333337)
    """
    shape, (q, k) = _args(q, k)
    return _result(2.0 * _gamma_inv(0.5 * k, q, upper=False), shape)


@_scalar_path(lambda p, k: 2.0 * _gamma_inv_scalar(0.5 * k, p, True))
def chi2_isf(p, k):
    r"""Chi-square inverse survival function: the ``x`` with ``Q(k/2, x/2) = p``, as ``scipy.stats.chi2.isf``.

    >>> round(float(chi2_isf(0.05, 1)), 10), round(float(chi2_isf(1e-300, 2)), 6)
    (3.8414588207, 1381.551056)
    """
    shape, (p, k) = _args(p, k)
    return _result(2.0 * _gamma_inv(0.5 * k, p, upper=True), shape)


# ---------------------------------------------------------------------------------------------
# normal
# ---------------------------------------------------------------------------------------------

def norm_cdf(x):
    r"""Standard normal CDF ``Phi(x) = erfc(-x / sqrt 2) / 2``, as ``scipy.special.ndtr``.

    ``math.erfc`` element by element; accurate relative to itself in both tails, and
    ``norm_cdf(-40)`` (3.6e-350) underflows to 0 as in scipy.

    >>> round(float(norm_cdf(1.959963984540054)), 12), float(norm_cdf(-40.0))
    (0.975, 0.0)
    """
    shape, (x,) = _args(x)
    return _result(0.5 * _erfc(-x * _SQRT1_2), shape)


def norm_sf(x):
    r"""Standard normal survival function ``1 - Phi(x) = erfc(x / sqrt 2) / 2``, as ``scipy.stats.norm.sf``.

    >>> f"{float(norm_sf(10.0)):.10e}", float(norm_sf(40.0))     # 3.6e-350 underflows, as in scipy
    ('7.6198530242e-24', 0.0)
    """
    shape, (x,) = _args(x)
    return _result(0.5 * _erfc(x * _SQRT1_2), shape)


# Wichura's AS 241 (PPND16) rational approximations, coefficients highest power first
_AS241_A = [2.5090809287301226727e+3, 3.3430575583588128105e+4, 6.7265770927008700853e+4,
            4.5921953931549871457e+4, 1.3731693765509461125e+4, 1.9715909503065514427e+3,
            1.3314166789178437745e+2, 3.3871328727963666080e+0]
_AS241_B = [5.2264952788528545610e+3, 2.8729085735721942674e+4, 3.9307895800092710610e+4,
            2.1213794301586595867e+4, 5.3941960214247511077e+3, 6.8718700749205790830e+2,
            4.2313330701600911252e+1, 1.0]
_AS241_C = [7.7454501427834140764e-4, 2.2723844989269184583e-2, 2.4178072517745061177e-1,
            1.2704582524523683826e+0, 3.6478483247632046050e+0, 5.7694972214606914055e+0,
            4.6303378461565452959e+0, 1.4234371107496835773e+0]
_AS241_D = [1.0507500716444168432e-9, 5.4759380849953449460e-4, 1.5198666563616457197e-2,
            1.4810397642748007459e-1, 6.8976733498510000455e-1, 1.6763848301838038494e+0,
            2.0531916266377588219e+0, 1.0]
_AS241_E = [2.0103343992922881326e-7, 2.7115555687434875782e-5, 1.2426609473880784386e-3,
            2.6532189526576123093e-2, 2.9656057182850489123e-1, 1.7848265399172913358e+0,
            5.4637849111641143699e+0, 6.6579046435011037772e+0]
_AS241_F = [2.0442631033899397856e-15, 1.4215117583164458887e-7, 1.8463183175100546818e-5,
            7.8686913114561325910e-4, 1.4875361290850614853e-2, 1.3692988092273580531e-1,
            5.9983220655588793769e-1, 1.0]


def _ndtri_central(q):
    """``Phi^-1(1/2 + q)`` for ``|q| <= 0.425``, from ``q`` itself (AS 241's central approximation)."""
    r = 0.180625 - q * q
    return q * _polyval(_AS241_A, r) / _polyval(_AS241_B, r)


def _polyval(coefs, x):
    """Horner's rule, highest power first, as ``np.polyval`` (floats or arrays)."""
    y = 0.0
    for c in coefs:
        y = y * x + c
    return y


def _ndtri_tail(r, far):
    """AS 241's tail approximations in ``r = sqrt(-log(min(p, 1 - p)))``, for ``r <= 5`` and (``far``) beyond."""
    if far:
        return _polyval(_AS241_E, r - 5.0) / _polyval(_AS241_F, r - 5.0)
    return _polyval(_AS241_C, r - 1.6) / _polyval(_AS241_D, r - 1.6)


def _ndtri_scalar(p):
    """:func:`_ndtri` of one Python float ``0 < p < 1``."""
    q = p - 0.5
    if abs(q) <= 0.425:
        return _ndtri_central(q)
    r = math.sqrt(-math.log(p if q < 0 else 1.0 - p))
    v = _ndtri_tail(r, r > 5.0)
    return -v if q < 0 else v


def _ndtri(p):
    """AS 241 on a 1-D (or 0-d) float array; see :func:`norm_ppf`."""
    p = np.asarray(p, dtype=float)
    out = np.full(p.shape, np.nan)
    q = p - 0.5
    with np.errstate(invalid="ignore", divide="ignore"):
        central = np.abs(q) <= 0.425
        tail = ~central & (p > 0) & (p < 1)
        out[p == 0] = -np.inf
        out[p == 1] = np.inf
    if central.any():
        out[central] = _ndtri_central(q[central])
    if tail.any():
        qt = q[tail]
        r = np.sqrt(-np.log(np.where(qt < 0, p[tail], 1.0 - p[tail])))
        v = np.where(r <= 5.0, _ndtri_tail(r, False), _ndtri_tail(r, True))
        out[tail] = np.where(qt < 0, -v, v)
    return out


def norm_ppf(q):
    r"""Standard normal quantile ``Phi^-1(q)``, as ``scipy.special.ndtri``.

    Algorithm: Wichura's AS 241 [W88] (the one behind ``statistics.NormalDist.inv_cdf``), three
    rational approximations in ``q - 1/2`` and in ``sqrt(-log(min(q, 1 - q)))``, relative error
    about 1e-16, vectorised; ``q`` down to 1e-300. ``q = 0 / 1`` give ``-inf / inf``, ``q``
    outside [0, 1] gives NaN.

    >>> round(float(norm_ppf(0.975)), 12), float(norm_ppf(0.5)), float(norm_ppf(0.0))
    (1.95996398454, 0.0, -inf)
    """
    shape, (q,) = _args(q)
    return _result(_ndtri(q), shape)


# ---------------------------------------------------------------------------------------------
# incomplete beta function, Student t, binomial
# ---------------------------------------------------------------------------------------------

def _neg_log_beta(a, b):
    """``-log B(a, b) = log Gamma(a+b) - log Gamma(a) - log Gamma(b)`` for positive ``a``, ``b``.

    Parameters >= 10 go through Stirling's series with the large terms cancelled analytically:
    one large (``L``, the other ``S``): ``log Gamma(L+S) - log Gamma(L) = (L - 1/2) log1p(S/L) +
    S log(L + S) - S + log Gamma*(L+S) - log Gamma*(L)``; both large:
    ``a log((a+b)/a) + b log((a+b)/b) + log(ab / (2 pi (a+b))) / 2 + lgstar terms``.
    """
    out = np.empty_like(a)
    big_a, big_b = a >= 10.0, b >= 10.0
    neither = ~big_a & ~big_b
    if neither.any():
        an, bn = a[neither], b[neither]
        out[neither] = _lgamma(an + bn) - _lgamma(an) - _lgamma(bn)
    one = big_a != big_b
    if one.any():
        lg = np.where(big_a, a, b)[one]
        sm = np.where(big_a, b, a)[one]
        out[one] = ((lg - 0.5) * np.log1p(sm / lg) + sm * np.log(lg + sm) - sm + _lgstar(lg + sm)
                    - _lgstar(lg) - _lgamma(sm))
    both = big_a & big_b
    if both.any():
        ab, bb = a[both], b[both]
        apb = ab + bb
        out[both] = (ab * np.log1p(bb / ab) + bb * np.log1p(ab / bb) + 0.5 * (np.log(ab * bb / apb) - _LOG_2PI)
                     + _lgstar(apb) - _lgstar(ab) - _lgstar(bb))
    return out


def _log_beta_power(a, b, x, y):
    """``log(x^a y^b / B(a, b))`` for positive arguments, ``y = 1 - x``.

    The smaller of ``x`` and ``y`` is taken as exact and the logarithm of the other is ``log1p`` of
    minus it (a caller's ``y = 1 - p`` is rounded; ``log(1 - p)`` from it would be off by
    ``1e-16 / p`` relative). For ``a, b >= 10``, with ``x0 = a / (a+b)``, ``y0 = b / (a+b)`` and
    ``d = x - x0 = y0 - y``: ``a log1pmx(d / x0) + b log1pmx(-d / y0) + log(ab / (2 pi (a+b))) / 2
    + lgstar(a+b) - lgstar(a) - lgstar(b)``. The terms of size ``a log x`` cancel analytically
    (``a d / x0 = b d / y0``), which keeps binomial tails of n = 1e5 trials at 1e-14 relative.
    """
    small_x = x <= y
    with np.errstate(divide="ignore"):
        lx = np.where(small_x, np.log(x), np.log1p(-y))
        ly = np.where(small_x, np.log1p(-x), np.log(y))
    out = a * lx + b * ly + _neg_log_beta(a, b)
    both = (a >= 10.0) & (b >= 10.0)
    if both.any():
        ab, bb, xb, yb = a[both], b[both], x[both], y[both]
        apb = ab + bb
        x0, y0 = ab / apb, bb / apb
        d = np.where(small_x[both], xb - x0, y0 - yb)
        out[both] = (ab * _log_ratio_m1(xb, x0, d / x0) + bb * _log_ratio_m1(yb, y0, -d / y0)
                     + 0.5 * (np.log(ab * bb / apb) - _LOG_2PI) + _lgstar(apb) - _lgstar(ab) - _lgstar(bb))
    return out


def _beta_cf(a, b, x, vec):
    """The continued fraction of [NR] 6.4.5 by modified Lentz, so that
    ``I_x(a, b) = x^a (1-x)^b / (a B(a, b)) * cf``; converges fast for ``x < (a+1) / (a+b+2)``."""
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = 1.0
    d = 1.0 / _floor_tiny(1.0 - qab * x / qap, vec)
    h = d
    done = False
    for m in range(1, _MAXIT):
        m2 = 2.0 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 / _floor_tiny(1.0 + aa * d, vec)
        c = _floor_tiny(1.0 + aa / c, vec)
        even = d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 / _floor_tiny(1.0 + aa * d, vec)
        c = _floor_tiny(1.0 + aa / c, vec)
        delta = d * c
        h, done = _advance(h, even * delta, done, abs(delta - 1.0) <= _CF_EPS, vec)
        if _all(done, vec):
            break
    return h


def _betainc(a, b, x, y, logs=False):
    """``I_x(a, b)`` (its log if ``logs``) on 1-D arrays, ``a, b > 0``, ``0 <= x <= 1``, ``y = 1 - x``
    given separately (as accurately as the caller knows it: ``t^2 / (df + t^2)`` for Student t)."""
    out = np.where(x <= 0, -np.inf if logs else 0.0, 0.0 if logs else 1.0)
    mid = np.flatnonzero((x > 0) & (y > 0))
    if mid.size:
        a, b, x, y = a[mid], b[mid], x[mid], y[mid]
        swap = x > (a + 1.0) / (a + b + 2.0)      # then I_x(a, b) = 1 - I_y(b, a)
        a, b, x, y = np.where(swap, b, a), np.where(swap, a, b), np.where(swap, y, x), np.where(swap, x, y)
        logw = _log_beta_power(a, b, x, y) + np.log(_iterate(_beta_cf, a, b, x) / a)
        with np.errstate(under="ignore"):
            w = np.exp(logw)
        out[mid] = np.where(swap, np.log1p(-w), logw) if logs else np.where(swap, 1.0 - w, w)
    return out


def betainc(a, b, x):
    r"""Regularised incomplete beta function ``I_x(a, b)``, as ``scipy.special.betainc``.

    .. math:: I_x(a, b) = \frac{1}{B(a, b)} \int_0^x t^{a-1} (1-t)^{b-1}\, dt

    Algorithm ([NR] 6.4): ``I_x(a, b) = x^a (1-x)^b / (a B(a, b))`` times a continued fraction
    evaluated by modified Lentz, used directly for ``x < (a+1) / (a+b+2)`` and through
    ``I_x(a, b) = 1 - I_(1-x)(b, a)`` otherwise; ``O(sqrt(max(a, b)))`` iterations at worst. The
    prefactor uses Stirling's series for parameters >= 10 (accurate for ``a + b`` of 1e5 and
    more). ``x = 0 / 1`` give ``0 / 1``; ``a = 0`` gives 1 and ``b = 0`` gives 0 (as scipy);
    ``x`` outside [0, 1], negative parameters or NaN give NaN.

    >>> round(float(betainc(2.0, 3.0, 0.4)), 12)       # 1 - 0.6^4 - 4 (0.4) 0.6^3
    0.5248
    """
    shape, (a, b, x) = _args(a, b, x)
    out = np.full(a.shape, np.nan)
    with np.errstate(invalid="ignore"):
        ok = (a >= 0) & (b >= 0) & (x >= 0) & (x <= 1) & ~((a == 0) & (b == 0))
        out[ok & (a == 0)] = 1.0
        out[ok & (b == 0) & (a > 0)] = 0.0
        mid = ok & (a > 0) & (b > 0) & (a < np.inf) & (b < np.inf)
    if mid.any():
        xm = x[mid]
        out[mid] = _betainc(a[mid], b[mid], xm, 1.0 - xm)
    return _result(out, shape)


def _t_log_tail(s, nu):
    """``log P(T > s)`` and ``log(1 + s^2 / nu)`` for ``s >= 0`` (1-D arrays).

    ``P(T > s) = I_z(nu/2, 1/2) / 2`` with ``z = nu / (nu + s^2)`` and ``1 - z = s^2 / (nu + s^2)``
    both formed without rounding to 1; for ``s^2 / nu > 1e20`` (where ``s^2`` may overflow) the
    leading term ``z^(nu/2) / (nu B(nu/2, 1/2))``, whose relative error is ``O(z)``.
    """
    with np.errstate(over="ignore"):
        v = s * s / nu
    logt, log1pv = np.empty_like(s), np.empty_like(s)
    far = v > 1e20
    if far.any():
        sf, nf = s[far], nu[far]
        with np.errstate(divide="ignore"):
            log1pv[far] = 2.0 * np.log(sf) - np.log(nf)
        logt[far] = -0.5 * nf * log1pv[far] - np.log(nf) + _neg_log_beta(0.5 * nf, np.full(nf.shape, 0.5))
    near = ~far
    if near.any():
        vn, nn = v[near], nu[near]
        log1pv[near] = np.log1p(vn)
        logt[near] = math.log(0.5) + _betainc(0.5 * nn, np.full(nn.shape, 0.5), 1.0 / (1.0 + vn), vn / (1.0 + vn),
                                              logs=True)
    return logt, log1pv


def t_cdf(x, df):
    r"""Student t CDF with ``df`` degrees of freedom, as ``scipy.stats.t.cdf`` / ``scipy.special.stdtr``.

    .. math:: F_\nu(x) = 1 - \tfrac12 I_{\nu / (\nu + x^2)}\left(\tfrac{\nu}{2}, \tfrac12\right) \quad (x \ge 0),
              \qquad F_\nu(-x) = 1 - F_\nu(x)

    via :func:`betainc`; ``df = inf`` is the normal distribution, ``df <= 0`` gives NaN.

    >>> round(float(t_cdf(1.0, 1)), 12)               # Cauchy: 1/2 + atan(1)/pi
    0.75
    """
    shape, (x, df) = _args(x, df)
    out = np.full(x.shape, np.nan)
    with np.errstate(invalid="ignore"):
        ok = (df > 0) & ~np.isnan(x)
        normal = ok & (df == np.inf)
        fin = ok & (df < np.inf)
    if normal.any():
        out[normal] = 0.5 * _erfc(-x[normal] * _SQRT1_2)
    if fin.any():
        xf = x[fin]
        with np.errstate(under="ignore"):
            tail = np.exp(_t_log_tail(np.abs(xf), df[fin])[0])
        out[fin] = np.where(xf > 0, 1.0 - tail, tail)
    return _result(out, shape)


def _t_inverse(nu, p, c):
    """``s > 0`` with ``P(T_nu > s) = p``, ``0 < p < 1/2``, ``c = 1/2 - p`` (1-D arrays).

    Newton's method in ``u = log s`` on the log of the smaller side, as in ``_gamma_newton``: the
    tail ``P(T > s) = p`` for ``p <= 1/4`` (decreasing in ``u``, approached from the right), else
    the centre ``P(0 < T < s) = I_(s^2/(nu+s^2))(1/2, nu/2) / 2 = c`` (increasing, approached from
    the left), which keeps the relative accuracy of small ``s`` (``q`` near 1/2). Start: the
    Cornish-Fisher expansion ``s = z + (z^3 + z) / (4 nu) + (5 z^5 + 16 z^3 + 3 z) / (96 nu^2)``
    (``z`` the normal quantile), kept on the side of convergence by valid bounds: for the tail
    ``s <= sqrt(nu) (nu B(nu/2, 1/2) p)^(-1/nu)`` (the density's power-law bound
    ``f(s) <= nu^(nu/2) s^(-nu-1) / B``), for the centre ``s >= c / f(0)`` (``f`` decreasing).
    """
    z = -_ndtri(p)
    z2 = z * z
    s = z + z * (z2 + 1.0) / (4.0 * nu) + z * ((5.0 * z2 + 16.0) * z2 + 3.0) / (96.0 * nu * nu)
    nlb = _neg_log_beta(0.5 * nu, np.full(nu.shape, 0.5))
    centre = c < 0.25
    direction = np.where(centre, 1.0, -1.0)      # sign of d log(side) / du
    target = np.log(np.where(centre, c, p))
    with np.errstate(over="ignore"):
        bound = np.where(centre, c * np.exp(0.5 * np.log(nu) - nlb),
                         np.sqrt(nu) * np.exp(-(np.log(nu) - nlb + target) / nu))
    s = np.where(centre, np.maximum(s, bound), np.minimum(s, bound))
    active = np.arange(nu.size)
    for it in range(200):
        n, ss, dr, cen = nu[active], s[active], direction[active], centre[active]
        logt, log1pv = _t_log_tail(ss, n)
        if cen.any():
            v = ss[cen] * ss[cen] / n[cen]
            logt[cen] = math.log(0.5) + _betainc(np.full(v.shape, 0.5), 0.5 * n[cen], v / (1.0 + v), 1.0 / (1.0 + v),
                                                 logs=True)
        with np.errstate(all="ignore"):
            logf = -0.5 * (n + 1.0) * log1pv - 0.5 * np.log(n) + nlb[active]       # log density
            step = -dr * (logt - target[active]) * np.exp(logt - np.log(ss) - logf)
            step = np.where(np.isfinite(step), step, -1.0)
            sn = ss * np.exp(step)
        sn = np.where(cen, np.maximum(sn, bound[active]), np.minimum(sn, bound[active]))
        # a tiny step away from the side Newton converges from is rounding noise at the root
        noise = (dr * step < 0) & (np.abs(step) < 1e-9) if it else np.zeros(step.shape, bool)
        s[active] = np.where(noise, ss, sn)
        done = noise | (np.abs(step) <= 1e-15) | (sn == ss)
        active = active[~done]
        if not active.size:
            break
    return s


def t_ppf(q, df):
    r"""Student t quantile ``F_nu^-1(q)``, as ``scipy.stats.t.ppf`` / ``scipy.special.stdtrit``.

    Solves the smaller tail ``P(T > s) = min(q, 1 - q)`` by safeguarded Newton iteration in
    ``log s`` (see ``_t_inverse``), then ``t = -+ s``. ``q = 1/2`` gives 0, ``q = 0 / 1`` give
    ``-inf / inf``, ``df = inf`` the normal quantile, ``df <= 0`` or ``q`` outside [0, 1] NaN.

    >>> round(float(t_ppf(0.975, 1)), 10), round(float(t_ppf(0.975, 10)), 10)
    (12.7062047362, 2.228138852)
    """
    shape, (q, df) = _args(q, df)
    out = np.full(q.shape, np.nan)
    with np.errstate(invalid="ignore"):
        ok = (df > 0) & (q >= 0) & (q <= 1)
        out[ok & (df == np.inf)] = _ndtri(q[ok & (df == np.inf)])
        fin = ok & (df < np.inf)
        out[fin & (q == 0)] = -np.inf
        out[fin & (q == 1)] = np.inf
        out[fin & (q == 0.5)] = 0.0
        mid = np.flatnonzero(fin & (q > 0) & (q < 1) & (q != 0.5))
    if mid.size:
        qm = q[mid]
        s = _t_inverse(df[mid], np.minimum(qm, 1.0 - qm), np.abs(qm - 0.5))
        out[mid] = np.where(qm < 0.5, -s, s)
    return _result(out, shape)


def binom_sf(k, n, p):
    r"""Binomial survival function ``P(X > k)`` for ``X ~ Binomial(n, p)``, as ``scipy.stats.binom.sf``.

    .. math:: P(X > k) = \sum_{j=k+1}^{n} \binom{n}{j} p^j (1-p)^{n-j} = I_p(k + 1, n - k)

    ``k`` is rounded down; ``k < 0`` gives 1 and ``k >= n`` gives 0; ``p`` outside [0, 1] or
    ``n < 0`` gives NaN. ``I_p`` from :func:`betainc`, accurate for ``n`` of 1e5 and more.

    >>> round(float(binom_sf(2, 10, 0.1)), 12), float(binom_sf(-1, 10, 0.1)), float(binom_sf(10, 10, 0.1))
    (0.0701908264, 1.0, 0.0)
    """
    shape, (k, n, p) = _args(k, n, p)
    out = np.full(k.shape, np.nan)
    k = np.floor(k)
    with np.errstate(invalid="ignore"):
        ok = (n >= 0) & (p >= 0) & (p <= 1) & ~np.isnan(k)
        out[ok & (k < 0)] = 1.0
        out[ok & (k >= n)] = 0.0
        mid = ok & (k >= 0) & (k < n)
    if mid.any():
        km, pm = k[mid], p[mid]
        out[mid] = _betainc(km + 1.0, n[mid] - km, pm, 1.0 - pm)
    return _result(out, shape)
