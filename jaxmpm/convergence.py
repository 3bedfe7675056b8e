"""Discretisation error from three resolutions: observed order, Richardson extrapolation and
the grid convergence index (NumPy, outside jit).

The procedure is Celik et al. (2008, "Procedure for estimation and reporting of uncertainty
due to discretization in CFD applications", J. Fluids Eng. 130, 078001), after Roache: with
``h1 < h2 < h3`` (fine to coarse), ``r21 = h2 / h1``, ``r32 = h3 / h2`` and the changes
``e21 = f2 - f1``, ``e32 = f3 - f2``, the observed order ``p`` solves

    p = | ln |e32 / e21| + ln((r21^p - s) / (r32^p - s)) | / ln r21,   s = sign(e32 / e21),

(solved here by Brent's method; for a constant ratio it is ``ln |e32 / e21| / ln r``), the
extrapolated value is ``(r21^p f1 - f2) / (r21^p - 1)`` and the fine grid's convergence index
``1.25 |e21 / f1| / (r21^p - 1)``.  A metric whose changes alternate in sign (``s < 0``)
converges oscillatorily, or not at all, and one whose changes do not shrink as a power law
of positive order's would diverges: neither has an order, and none is quoted.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.optimize import brentq


class Convergence(NamedTuple):
    """One metric over three resolutions, fine to coarse."""

    values: tuple[float, float, float]
    change: float  # |f1 - f2| / |f1|: the relative change between the two finest
    order: float  # observed order p (NaN: oscillatory, unchanged or not convergent)
    extrapolated: float  # Richardson estimate of the converged value (NaN without p)
    gci: float  # the fine grid's convergence index, relative (NaN without p)
    behaviour: str  # monotone, oscillatory, unchanged or diverging


def observed_order(e21: float, e32: float, r21: float, r32: float) -> float:
    """The observed order ``p > 0`` of changes ``e21`` (fine) and ``e32`` (coarse) of one
    sign at refinement ratios ``r21``, ``r32`` (> 1): the root of Celik et al.'s equation
    (with ``s = 1``), by Brent's method; NaN where none exists (changes of opposite signs
    or zero, or changes that do not shrink as fast as a power law of positive order)."""
    if e21 == 0 or e32 == 0 or (e32 > 0) != (e21 > 0):
        return math.nan
    target = math.log(abs(e32 / e21))

    def residual(p):
        return p * math.log(r21) + math.log(r32**p - 1) - math.log(r21**p - 1) - target

    lo, hi = 1e-6, 60.0
    if residual(lo) >= 0 or residual(hi) <= 0:  # increasing in p: no root above lo
        return math.nan
    return float(brentq(residual, lo, hi, xtol=1e-14, rtol=1e-13))


def study(values, h) -> Convergence:
    """The convergence of ``values`` computed at spacings ``h`` (three of each, any order;
    the spacings distinct and positive)."""
    h = np.asarray(h, np.float64)
    f = np.asarray(values, np.float64)
    if h.shape != (3,) or f.shape != (3,):
        raise ValueError(f"three spacings and three values are needed, got {h.size} and {f.size}")
    if np.any(h <= 0) or len(set(h.tolist())) < 3:
        raise ValueError(f"spacings = {h.tolist()} are invalid: must be three distinct values > 0")
    order = np.argsort(h)
    (h1, h2, h3), (f1, f2, f3) = (tuple(float(a) for a in x[order]) for x in (h, f))
    e21, e32 = f2 - f1, f3 - f2
    change = abs(e21) / abs(f1) if f1 != 0 else (0.0 if e21 == 0 else math.inf)
    p = observed_order(e21, e32, h2 / h1, h3 / h2)
    if e21 == 0 and e32 == 0:
        behaviour = "unchanged"
    elif e21 * e32 < 0:
        behaviour = "oscillatory"
    elif math.isnan(p):
        behaviour = "diverging"  # the changes do not shrink as a positive order's would
    else:
        behaviour = "monotone"
    if behaviour != "monotone":
        return Convergence((f1, f2, f3), change, math.nan, math.nan, math.nan, behaviour)
    rp = (h2 / h1) ** p
    extrapolated = (rp * f1 - f2) / (rp - 1)
    gci = 1.25 * (abs(e21 / f1) if f1 != 0 else math.inf) / (rp - 1)
    return Convergence((f1, f2, f3), change, p, extrapolated, gci, behaviour)
