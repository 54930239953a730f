"""The distribution functions the audit uses, named as in ``scipy.stats`` and computed by
``scipy.special``.

scipy is imported here and only here, on the first call: commands that compute nothing
(``ekf-audit explain``, ``--help``) never pay for it. The ufuncs are the ones ``scipy.stats``'
``chi2``, ``norm`` and ``t`` call themselves (``scipy.stats`` alone takes about a second to
import, ``scipy.special`` about 0.2 s). Every function broadcasts and returns a ``numpy.float64``
for scalar input, an array otherwise.

>>> round(float(chi2_sf(3.841458820694124, 1)), 6), round(float(norm_ppf(0.975)), 6)
(0.05, 1.959964)
>>> round(float(binom_sf(2, 10, 0.1)), 6), float(binom_sf(-1, 10, 0.1))
(0.070191, 1.0)
"""

from __future__ import annotations

import functools

__all__ = ["chi2_sf", "chi2_cdf", "chi2_ppf", "chi2_isf", "norm_sf", "norm_ppf", "t_ppf", "binom_sf"]


@functools.cache
def _special():
    import scipy.special
    return scipy.special


def chi2_sf(x, k):
    """P(X > x) for X ~ chi2(k)."""
    return _special().chdtrc(k, x)


def chi2_cdf(x, k):
    """P(X <= x) for X ~ chi2(k)."""
    return _special().chdtr(k, x)


def chi2_ppf(q, k):
    """The q-quantile of chi2(k) (``scipy.stats.chi2.ppf``: 2 P^-1(k/2, q))."""
    return 2.0 * _special().gammaincinv(k / 2.0, q)


def chi2_isf(p, k):
    """The x with P(X > x) = p for X ~ chi2(k)."""
    return _special().chdtri(k, p)


def norm_sf(x):
    """P(Z > x) for a standard normal Z."""
    return _special().ndtr(-x)


def norm_ppf(q):
    """The q-quantile of the standard normal."""
    return _special().ndtri(q)


def t_ppf(q, df):
    """The q-quantile of Student's t with df degrees of freedom."""
    return _special().stdtrit(df, q)


def t_sf(x, df):
    """Student-t upper tail, ``scipy.stats.t.sf``."""
    return _special().stdtr(df, -x)


def binom_sf(k, n, p):
    """P(X > k) for X ~ Binomial(n, p): 1 for k < 0, 0 for k >= n."""
    return _special().bdtrc(k, n, p)
