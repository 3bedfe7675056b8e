"""The observed order, Richardson extrapolation and grid convergence index of three
resolutions (``jaxmpm.convergence``), against exact power laws and the worked example of
Celik et al. (2008)."""

import math

import numpy as np
import pytest

from jaxmpm.convergence import study


def test_the_worked_example_of_celik_et_al_2008():
    """Their Table 1 (three grids, r21 = 1.5, r32 = 1.333): p = 1.53, the extrapolated
    value 6.1685, an approximate relative error of 1.5 % and a fine-grid GCI of 2.17 %, as
    printed (to their digits)."""
    c = study([6.063, 5.972, 5.863], [1.0, 1.5, 2.0])
    assert c.behaviour == "monotone"
    assert round(c.order, 2) == 1.53
    assert round(c.extrapolated, 4) == 6.1685
    assert round(100 * c.change, 1) == 1.5
    assert round(100 * c.gci, 2) == 2.17


@pytest.mark.parametrize("h", [(1.0, 2.0, 4.0), (1.0, 1.3, 2.0), (2.0, 4.0, 3.0)])
@pytest.mark.parametrize("p", [1.0, 2.0, 0.7])
def test_an_exact_power_law_gives_its_order_and_limit(h, p):
    """``f = f0 + C h^p`` at any three spacings (constant or varying ratio, in any order)
    gives back ``p`` and ``f0`` to round-off."""
    f0, C = 3.0, -0.8
    c = study([f0 + C * x**p for x in h], h)
    assert c.behaviour == "monotone"
    assert c.order == pytest.approx(p, rel=1e-9)
    assert c.extrapolated == pytest.approx(f0, rel=1e-9)
    hs = sorted(h)
    assert c.change == pytest.approx(abs(C * (hs[1] ** p - hs[0] ** p)) / abs(f0 + C * hs[0] ** p))


def test_alternating_unchanged_and_growing_changes_have_no_order():
    oscillating = study([1.0, 1.2, 0.9], [1.0, 2.0, 4.0])
    assert oscillating.behaviour == "oscillatory" and math.isnan(oscillating.order)
    assert math.isnan(oscillating.extrapolated) and math.isnan(oscillating.gci)
    assert oscillating.change == pytest.approx(0.2)
    growing = study([1.0, 2.0, 2.5], [1.0, 2.0, 4.0])  # the finer step changes more
    assert growing.behaviour == "diverging" and math.isnan(growing.order)
    same = study([2.0, 2.0, 2.0], [1.0, 2.0, 4.0])
    assert same.behaviour == "unchanged" and same.change == 0.0


@pytest.mark.parametrize(
    "h, words",
    [((1.0, 1.0, 2.0), "three distinct"), ((0.0, 1.0, 2.0), "> 0"), ((1.0, 2.0), "three")],
)
def test_bad_spacings_are_refused(h, words):
    with pytest.raises(ValueError, match=words):
        study(np.ones(len(h)), h)
