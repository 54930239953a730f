"""auditor.stats.distributions against scipy.special / scipy.stats.

The run-time code must not import scipy (its import costs 0.11-0.17 s of the CLI's budget); scipy
is imported here only, as the reference. Target: relative error <= 1e-9, absolute <= 1e-300 where
values underflow. Where scipy itself is off (checked against exact sums or round trips), the test
says so and checks against the better reference instead.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings
from fractions import Fraction

import numpy as np
import pytest
from scipy import special, stats

from auditor.stats import distributions as D

RTOL = 1e-9
A_GRID = [0.5, 1, 1.5, 2, 3, 5, 10, 25, 50, 100, 500, 1000, 5000, 2e4, 1e5]
Q_GRID = np.array([1e-300, 1e-100, 1e-12, 1e-6, 0.005, 0.025, 0.5, 0.975, 0.995, 1 - 1e-9, 1 - 1e-15, 1 - 1e-16])
K_GRID = [1, 2, 3, 4, 5, 10, 20, 50, 100, 1000, 1e4, 2e4, 4e4, 2e5]
T_DF = [1, 2, 3, 5, 10, 30, 100, 1e4]
# quantiles across the whole range, both tails
Q_WIDE = np.concatenate([Q_GRID, np.geomspace(1e-300, 0.5, 300), 1 - np.geomspace(1e-16, 0.5, 200)])


def rel_error(actual, expected):
    """Elementwise relative error; 0 where equal (inf, NaN included) or both below 1e-300."""
    actual, expected = np.broadcast_arrays(np.asarray(actual, float), np.asarray(expected, float))
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.abs(actual - expected) / np.abs(expected)
        same = (actual == expected) | (np.isnan(actual) & np.isnan(expected)) | (np.abs(actual - expected) <= 1e-300)
    return np.where(same, 0.0, np.where(np.isnan(err), np.inf, err))


def assert_close(actual, expected, rtol=RTOL, what=""):
    err = rel_error(actual, expected)
    bad = err > rtol
    if bad.any():
        i = np.flatnonzero(bad.ravel())[:5]
        a, e = np.broadcast_arrays(np.asarray(actual, float), np.asarray(expected, float))
        raise AssertionError(f"{what}: {bad.sum()} of {bad.size} beyond rtol {rtol}; e.g. "
                             f"{a.ravel()[i]} vs {e.ravel()[i]} (max rel err {err.max():.2e})")


def gamma_x_grid(a):
    x = np.concatenate([a * np.geomspace(1e-6, 20, 400), a * np.array([30.0, 100.0, 1000.0]),
                        a + np.sqrt(a) * np.linspace(-12, 12, 97), [1e-300, 1e-10, 0.5, 1.0, 2.0]])
    return x[x > 0]


# --- incomplete gamma ------------------------------------------------------------------------

@pytest.mark.parametrize("a", A_GRID)
def test_gammainc_gammaincc_match_scipy(a):
    x = gamma_x_grid(a)
    assert_close(D.gammainc(a, x), special.gammainc(a, x), what=f"gammainc a={a}")
    assert_close(D.gammaincc(a, x), special.gammaincc(a, x), what=f"gammaincc a={a}")


@pytest.mark.parametrize("a", A_GRID)
def test_gamma_inverses_match_scipy(a):
    assert_close(D.gammaincinv(a, Q_GRID), special.gammaincinv(a, Q_GRID), what=f"gammaincinv a={a}")
    assert_close(D.gammainccinv(a, Q_GRID), special.gammainccinv(a, Q_GRID), what=f"gammainccinv a={a}")
    q = np.geomspace(1e-300, 0.5, 60)
    # round trips through the (separately checked) forward functions, on the smaller tail, where
    # the quantile itself does not underflow (P(1/2, x) = 1e-300 at x = 7.9e-601)
    # the quantile itself does not underflow (P(1/2, x) = 1e-300 at x = 7.9e-601); rtol 1e-10 as
    # d log P / d log x reaches 1e4 at a = 1e5, which multiplies the 1e-16 of x
    x = D.gammaincinv(a, q)
    assert_close(D.gammainc(a, x[x > 1e-290]), q[x > 1e-290], rtol=1e-10, what="P(P^-1(q))")
    assert_close(D.gammaincc(a, D.gammainccinv(a, q)), q, rtol=1e-10, what="Q(Q^-1(q))")


def test_gamma_broadcasting_and_scalar_path():
    a = np.array([0.5, 3.0, 50.0, 5000.0])[:, None]
    x = np.array([0.1, 2.0, 40.0, 6000.0])[None, :]
    p = D.gammainc(a, x)
    assert p.shape == (4, 4)
    # single elements run on Python floats, arrays on numpy: the same numbers
    for i in range(4):
        for j in range(4):
            one = D.gammainc(float(a[i, 0]), float(x[0, j]))
            assert isinstance(one, np.float64)
            assert abs(one - p[i, j]) <= 1e-15 * p[i, j]
    assert isinstance(D.gammaincinv(2.0, 0.3), np.float64)
    assert D.gammaincinv([[2.0], [3.0]], [0.1, 0.2, 0.3]).shape == (2, 3)


# --- scalar fast path ------------------------------------------------------------------------

SCALAR_INVERSES = [  # (ours, scipy's, name of the shape parameter): called as f(a, q) or f(q, k)
    (D.gammaincinv, special.gammaincinv, "a"), (D.gammainccinv, special.gammainccinv, "a"),
    (D.chi2_ppf, stats.chi2.ppf, "k"), (D.chi2_isf, stats.chi2.isf, "k")]
SCALAR_FORWARD = [(D.gammainc, special.gammainc, "a"), (D.gammaincc, special.gammaincc, "a"),
                  (D.chi2_cdf, stats.chi2.cdf, "k"), (D.chi2_sf, stats.chi2.sf, "k")]
# CLI window bands: q of 0.025 / 0.975 / 0.5 and Bonferroni levels; plus the whole range
Q_SCALAR = np.concatenate([Q_GRID, [1e-7, 1e-9, 0.1, 0.3, 0.7, 0.9], np.geomspace(1e-300, 0.5, 40),
                           1 - np.geomspace(1e-16, 0.5, 20)])


def call(f, shape_name, shape, arg):
    return f(shape, arg) if shape_name == "a" else f(arg, 2 * shape)


@pytest.mark.parametrize("ours, theirs, shape_name", SCALAR_INVERSES, ids=[f[0].__name__ for f in SCALAR_INVERSES])
@pytest.mark.parametrize("a", A_GRID + [0.7, 9.99, 20.5, 50.5, 2e5])
def test_scalar_inverses_equal_vector_path(ours, theirs, shape_name, a):
    """One (q, a) at a time runs on Python floats (the CLI's bands): the same numbers as the array."""
    vec = call(ours, shape_name, a, Q_SCALAR)
    one = np.array([call(ours, shape_name, a, float(q)) for q in Q_SCALAR])
    assert_close(one, vec, rtol=1e-12, what=f"{ours.__name__} scalar vs vector, {shape_name}/2 = {a}")
    assert_close(one, call(theirs, shape_name, a, Q_SCALAR), what=f"{ours.__name__} scalar vs scipy")


@pytest.mark.parametrize("ours, theirs, shape_name", SCALAR_FORWARD, ids=[f[0].__name__ for f in SCALAR_FORWARD])
@pytest.mark.parametrize("a", A_GRID + [0.7, 20.5, 2e5])
def test_scalar_forward_equals_vector_path(ours, theirs, shape_name, a):
    x = gamma_x_grid(a)[::3] * (1 if shape_name == "a" else 2)
    vec = call(ours, shape_name, a, x)
    one = np.array([call(ours, shape_name, a, float(v)) for v in x])
    # 1e-12, not 1e-15: numpy's and math's log1p may differ by an ulp, times a log-tail of ~700
    assert_close(one, vec, rtol=1e-12, what=f"{ours.__name__} scalar vs vector, {shape_name}/2 = {a}")
    assert_close(one, call(theirs, shape_name, a, x), what=f"{ours.__name__} scalar vs scipy")


def test_scalar_path_is_taken_for_band_arguments():
    """The Python-float kernels must answer interior arguments themselves: handing over to the
    vectorised functions (which they do on a math exception) would be right but slow."""
    for f, _, shape_name in SCALAR_INVERSES:
        for a in A_GRID + [0.7, 2e5]:
            for q in Q_SCALAR[(Q_SCALAR > 0) & (Q_SCALAR < 1)].tolist():
                assert math.isfinite(call(f.scalar, shape_name, a, q)), (f.__name__, a, q)
    for f, _, shape_name in SCALAR_FORWARD:
        for a in A_GRID:
            for x in gamma_x_grid(a)[::7].tolist():
                assert math.isfinite(call(f.scalar, shape_name, a, x * (1 if shape_name == "a" else 2))), (f.__name__, a, x)


@pytest.mark.parametrize("ours, theirs, shape_name", SCALAR_INVERSES + SCALAR_FORWARD,
                         ids=[f[0].__name__ for f in SCALAR_INVERSES + SCALAR_FORWARD])
def test_scalar_edge_values_and_types(ours, theirs, shape_name):
    """Edge values (0, 1, NaN, inf, negative or zero shape) and every kind of scalar argument."""
    cases = [(s, v) for s in [0.0, -1.0, NAN, INF, 0.5, 1.0, 3.0, 1e5] for v in [0.0, 1.0, -0.5, 1.5, NAN, INF, 1e-300, 0.5]]
    shapes, args = (np.array(c) for c in zip(*cases))
    vec = ours(shapes, args) if shape_name == "a" else ours(args, shapes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for (s, v), want in zip(cases, vec):
            got = ours(s, v) if shape_name == "a" else ours(v, s)
            assert isinstance(got, np.float64) and rel_error(got, want) <= 1e-12, (ours.__name__, s, v, got, want)
            if s in (0.0, INF):     # NaN here (as the array path), where scipy gives some limits
                continue
            ref = theirs(s, v) if shape_name == "a" else theirs(v, s)
            assert rel_error(got, ref) <= RTOL, (ours.__name__, s, v, got, ref)
    want = call(ours, shape_name, np.array([3.0]), np.array([0.25]))[0]
    for s, v in [(3, 0.25), (np.float32(3), np.float64(0.25)), (np.int64(3), np.array(0.25)), (np.array(3.0), 0.25)]:
        got = call(ours, shape_name, s, v)
        assert isinstance(got, np.float64) and rel_error(got, want) <= 1e-12, (ours.__name__, type(s), type(v), got)


def test_temme_coefficients_against_exact_recurrence():
    """The double-precision table against the same recurrence in exact rationals."""

    def exact(kmax, nmax):
        length = nmax + 2 * kmax + 2
        m = [Fraction(0)] * (length + 2)
        m[1] = Fraction(1)
        for n in range(2, length + 2):
            m[n] = (m[n - 1] - sum(m[i] * (n + 1 - i) * m[n + 1 - i] for i in range(2, n))) / (n + 1)
        b = [Fraction(1)] + [Fraction(0)] * length
        for n in range(1, length + 1):
            b[n] = -sum(m[j + 1] * b[n - j] for j in range(1, n + 1))
        rows = [b[1:length]]
        for _ in range(1, kmax):
            prev = rows[-1]
            rows.append([-prev[1] * rows[0][n] + (n + 2) * prev[n + 2] for n in range(len(prev) - 2)])
        return [row[:nmax] for row in rows]

    table = D._temme_coefficients(25, 25)
    ref = exact(25, 25)
    # known values (DLMF 8.12.10 / scipy's igam.h): d00 = -1/3, d01 = 1/12, d10 = -1/540, d11 = -1/288
    assert table[0, 0] == pytest.approx(-1 / 3, rel=1e-15) and table[0, 1] == pytest.approx(1 / 12, rel=1e-15)
    assert table[1, 0] == pytest.approx(-1 / 540, rel=1e-14) and table[1, 1] == pytest.approx(-1 / 288, rel=1e-14)
    for k in range(4):          # the rows that matter at a > 20 (row k is divided by a^k)
        for n in range(25):
            assert table[k, n] == pytest.approx(float(ref[k][n]), rel=1e-10, abs=1e-30)


# --- chi-square ------------------------------------------------------------------------------

@pytest.mark.parametrize("k", K_GRID)
def test_chi2_match_scipy_stats(k):
    x = k * np.concatenate([np.geomspace(1e-6, 20, 300), [30.0, 100.0]])
    assert_close(D.chi2_cdf(x, k), stats.chi2.cdf(x, k), what=f"chi2_cdf k={k}")
    assert_close(D.chi2_sf(x, k), stats.chi2.sf(x, k), what=f"chi2_sf k={k}")
    assert_close(D.chi2_ppf(Q_GRID, k), stats.chi2.ppf(Q_GRID, k), what=f"chi2_ppf k={k}")
    assert_close(D.chi2_isf(Q_GRID, k), stats.chi2.isf(Q_GRID, k), what=f"chi2_isf k={k}")


def test_chi2_ppf_window_bands():
    """Many windows of a few distinct sizes (the deduplicated path) and of distinct sizes."""
    sizes = np.repeat([50.0, 51.0, 99.0], 400) * 3
    for q in (0.025, 0.975):
        assert_close(D.chi2_ppf(q, sizes), stats.chi2.ppf(q, sizes), what="repeated sizes")
    sizes = np.linspace(10, 30000, 200)
    assert_close(D.chi2_ppf([[0.025], [0.975]], sizes), stats.chi2.ppf([[0.025], [0.975]], sizes), what="sizes")


# --- normal ----------------------------------------------------------------------------------

def test_normal_match_scipy():
    x = np.concatenate([-np.geomspace(1e-8, 39, 400), [0.0], np.geomspace(1e-8, 39, 400)])
    assert_close(D.norm_cdf(x), special.ndtr(x), what="norm_cdf")
    assert_close(D.norm_sf(x), stats.norm.sf(x), what="norm_sf")
    assert_close(D.norm_ppf(Q_WIDE), special.ndtri(Q_WIDE), what="norm_ppf")
    # far tails underflow like scipy: norm_sf(40) = 3.6e-350 -> 0
    assert D.norm_sf(40.0) == 0.0 and D.norm_cdf(-40.0) == 0.0 and D.norm_cdf(40.0) == 1.0
    assert D.norm_sf(-40.0) == 1.0 and D.norm_sf(-5.0) == stats.norm.sf(-5.0)


# --- incomplete beta, Student t, binomial ----------------------------------------------------

@pytest.mark.parametrize("a", [0.5, 1, 2, 5, 10, 50, 100, 1e3, 1e4, 5e4])
def test_betainc_matches_scipy(a):
    for b in [0.5, 1, 2, 5, 10, 50, 100, 1e3, 1e4, 5e4]:
        x = np.concatenate([np.geomspace(1e-8, 0.5, 60), 1 - np.geomspace(1e-8, 0.5, 60), [a / (a + b)]])
        assert_close(D.betainc(a, b, x), special.betainc(a, b, x), what=f"betainc a={a} b={b}")


@pytest.mark.parametrize("df", T_DF)
def test_t_cdf_matches_scipy(df):
    x = np.concatenate([-np.geomspace(1e-6, 1e6, 200), [0.0], np.geomspace(1e-6, 1e6, 200)])
    assert_close(D.t_cdf(x, df), stats.t.cdf(x, df), what=f"t_cdf df={df}")


@pytest.mark.parametrize("df", T_DF)
def test_t_ppf_matches_scipy(df):
    ours, ref = D.t_ppf(Q_WIDE, df), stats.t.ppf(Q_WIDE, df)
    # scipy's stdtrit fails far in the tail for df = 3, 5, 10: +inf at q = 1e-300 (the quantile is
    # -1e100, -1.6e60, -2.6e30), and for df = 3 half the quantile for q in 1e-230..1e-170 (its own
    # stdtr of it is 8 q). Where the two differ, scipy's own cdf must reject its quantile and
    # accept ours.
    differ = rel_error(ours, ref) > RTOL
    with np.errstate(invalid="ignore"):
        assert (rel_error(special.stdtr(df, ref[differ]), Q_WIDE[differ]) > 1e-6).all()
    assert_close(special.stdtr(df, ours[differ]), Q_WIDE[differ], rtol=1e-12, what="stdtr(t_ppf)")
    assert (Q_WIDE[differ] < 1e-150).all()
    assert np.isfinite(ours[(Q_WIDE > 0) & (Q_WIDE < 1)]).all()
    # round trip on the smaller side, through our own (separately checked) cdf
    q = np.concatenate([np.geomspace(1e-300, 0.49, 80), 0.5 - np.geomspace(1e-12, 0.1, 20)])
    assert_close(D.t_cdf(D.t_ppf(q, df), df), q, rtol=1e-12, what="t_cdf(t_ppf(q))")


def binom_sf_exact(k, n, p):
    """P(X > k) as an exact rational sum (p taken exactly as the float it is)."""
    p = Fraction(p)
    return float(sum(math.comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(k + 1, n + 1)))


@pytest.mark.parametrize("n", [1, 2, 5, 10, 100, 1000, 10_000, 100_000])
def test_binom_sf_matches_scipy(n):
    for p in [1e-6, 1e-4, 1e-3, 0.01, 0.025, 0.05, 0.1, 0.3, 0.5]:
        sd = math.sqrt(n * p * (1 - p)) + 1
        k = np.unique(np.round(np.concatenate([np.linspace(-2, n + 2, 40), n * p + np.linspace(-10, 10, 21) * sd])))
        ours, ref = D.binom_sf(k, n, p), stats.binom.sf(k, n, p)
        off = rel_error(ours, ref) > RTOL
        # scipy is off by 1.7e-8 at P(X > 77), X ~ B(100, 1e-4) (7.3e-291): the exact sum decides
        for kk in k[off]:
            assert n <= 1000, (n, p, kk)
            assert_close(ours[k == kk], binom_sf_exact(int(kk), n, p), rtol=1e-12, what=f"binom exact n={n} p={p}")
        assert_close(ours[~off], ref[~off], what=f"binom_sf n={n} p={p}")


# --- edge values -----------------------------------------------------------------------------

NAN, INF = np.nan, np.inf

EDGES = [
    # (ours, scipy's, arguments in our order); scipy's given as (function, arguments in its order)
    (D.gammainc, special.gammainc, [(1, -1), (1, 0), (0, 1), (0, 0), (-1, 1), (1, INF), (INF, 1), (NAN, 1), (1, NAN)]),
    (D.gammaincc, special.gammaincc, [(1, -1), (1, 0), (0, 1), (0, 0), (-1, 1), (1, INF), (INF, 1), (NAN, 1)]),
    (D.gammaincinv, special.gammaincinv, [(1, 0), (1, 1), (1, -0.1), (1, 1.1), (0, 0.5), (-1, 0.5), (NAN, 0.5),
                                          (2, NAN), (3, 0.5)]),
    (D.gammainccinv, special.gammainccinv, [(1, 0), (1, 1), (1, -0.1), (0, 0.5), (NAN, 0.5), (3, 0.5)]),
    (D.chi2_cdf, stats.chi2.cdf, [(-1, 3), (0, 3), (INF, 3), (1, 0), (1, -1), (NAN, 3), (3, NAN)]),
    (D.chi2_sf, stats.chi2.sf, [(-1, 3), (0, 3), (INF, 3), (1, 0), (1, -1), (NAN, 3)]),
    (D.chi2_ppf, stats.chi2.ppf, [(0, 3), (1, 3), (-0.1, 3), (1.1, 3), (0.5, -1), (0.5, 0), (NAN, 3)]),
    (D.chi2_isf, stats.chi2.isf, [(0, 3), (1, 3), (-0.1, 3), (0.5, -1), (NAN, 3)]),
    (D.norm_cdf, special.ndtr, [(INF,), (-INF,), (NAN,), (-40,), (40,)]),
    (D.norm_sf, stats.norm.sf, [(INF,), (-INF,), (NAN,), (40,), (-40,)]),
    (D.norm_ppf, special.ndtri, [(0,), (1,), (0.5,), (1.5,), (-0.5,), (NAN,)]),
    (D.betainc, special.betainc, [(1, 2, 0), (1, 2, 1), (1, 2, -0.1), (1, 2, 1.1), (0, 2, 0.5), (2, 0, 0.5),
                                  (-1, 2, 0.5), (0, 0, 0.5), (NAN, 2, 0.5), (1, 2, NAN)]),
    (D.t_cdf, stats.t.cdf, [(INF, 3), (-INF, 3), (1, INF), (1, 0), (1, -1), (NAN, 3), (0, 3), (1e300, 1)]),
    (D.t_ppf, stats.t.ppf, [(0, 3), (1, 3), (0.5, 3), (0.975, INF), (0.5, 0), (1.1, 3), (NAN, 3)]),
    (D.binom_sf, stats.binom.sf, [(-1, 10, 0.1), (10, 10, 0.1), (11, 10, 0.1), (2.7, 10, 0.1), (2, 10, 0),
                                  (2, 10, 1), (2, 10, -0.1), (2, 10, 1.1), (0, 0, 0.5), (NAN, 10, 0.1)]),
]


@pytest.mark.parametrize("ours, theirs, cases", EDGES, ids=[e[0].__name__ for e in EDGES])
def test_edge_values_like_scipy(ours, theirs, cases):
    for args in cases:
        got, want = ours(*args), theirs(*args)
        assert isinstance(got, np.float64), (ours.__name__, args, type(got))
        assert (got == want) or (np.isnan(got) and np.isnan(want)) or abs(got - want) <= 1e-13 * abs(want), \
            (ours.__name__, args, got, want)


def test_invalid_inputs_give_nan_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(D.chi2_ppf(0.5, -2)) and np.isnan(D.chi2_cdf(1.0, -2)) and np.isnan(D.gammainc(-1.0, 1.0))
        assert np.isnan(D.t_ppf(0.3, -1)) and np.isnan(D.binom_sf(1, 10, 2.0)) and np.isnan(D.betainc(1, 1, 2.0))
        out = D.gammaincinv([0.5, 1.0, 2.0, 30.0], [1e-300, 0.5, 1 - 1e-16, 0.975])
    assert np.isfinite(out).all()


# --- no scipy at run time --------------------------------------------------------------------

def test_runtime_modules_do_not_import_scipy():
    code = ("import auditor.engine, auditor.stats.whiteness, auditor.stats.consistency, auditor.stats.bias, "
            "auditor.stats.delay; import sys; print('scipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_whiteness_dist_delegates():
    from auditor.stats.whiteness import dist

    assert dist.chi2_sf(3.0, 2) == D.chi2_sf(3.0, 2) and dist.chi2_cdf(3.0, 2) == D.chi2_cdf(3.0, 2)
    assert dist.chi2_isf(0.01, 4) == D.chi2_isf(0.01, 4) and dist.norm_ppf(0.9) == D.norm_ppf(0.9)
    assert dist.norm_sf(2.0) == D.norm_sf(2.0) and dist.norm_cdf(2.0) == D.norm_cdf(2.0)
    assert dist.t_ppf(0.975, 7) == D.t_ppf(0.975, 7)
    assert dist.binom_sf(3, 50, 0.02) == float(D.binom_sf(3, 50, 0.02)) and dist.binom_sf(-1, 5, 0.5) == 1.0
    assert isinstance(dist.binom_sf(3, 50, 0.02), float)
