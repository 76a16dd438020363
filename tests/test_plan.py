"""`lterror plan`: the N for an mse interval width and for a given power, against simulation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lterror.errors import InputError
from lterror.plan import plan, power, runs_for_power, runs_for_width
from lterror.stats import mean_interval

#: chi-square per-run mse with k = 8 degrees of freedom (cv 0.5): the N at which the descriptor's
#: own interval (bootstrap-t, lterror.stats.mean_interval) is 10 % wide on average, found by
#: bisection over 400 simulated ensembles per N (benchmarks/convergence.py, simulated_n)
SIMULATED_N = 385


def _mean_width(n: int, trials: int = 60) -> float:
    rng = np.random.default_rng(99)
    widths = []
    for _ in range(trials):
        x = rng.chisquare(8, n) / 8
        lo, hi = mean_interval(x, resamples=500)
        widths.append((hi - lo) / x.mean())
    return float(np.mean(widths))


def test_predicted_n_for_a_10_percent_width_is_within_25_percent_of_the_simulated_one():
    """Pilot of 200 runs (fixed seed). Over 200 pilot seeds the prediction is within 25 % of the
    simulated N in 0.99 of them (benchmarks/convergence.py, table 4): the false-failure rate."""
    pilot = np.random.default_rng(3).chisquare(8, 200) / 8
    n = runs_for_width(pilot, width=0.10)
    assert abs(n / SIMULATED_N - 1) <= 0.25, n
    # and the simulated N is what its name says: 10 % there, wider at half of it
    assert _mean_width(SIMULATED_N) == pytest.approx(0.10, abs=0.006)
    assert _mean_width(SIMULATED_N // 2) > 0.13


def test_power_grows_with_n_and_the_planned_n_reaches_it():
    pilot = np.random.default_rng(4).chisquare(8, 200) / 8
    n80 = runs_for_power(pilot, ratio=0.8, power_wanted=0.8)
    n95 = runs_for_power(pilot, ratio=0.8, power_wanted=0.95)
    assert 2 < n80 < n95
    assert power(pilot, pilot, 0.8, n80, seed=1) >= 0.75  # another simulation seed: within its noise
    assert power(pilot, pilot, 0.8, n80 // 2, seed=1) < 0.7
    # the normal approximation for a ratio of means with cv 0.5 each: N = 2 (0.5 z)^2 / log(0.8)^2
    analytic = 2 * 0.25 * (1.96 + 0.84) ** 2 / np.log(0.8) ** 2
    assert abs(n80 / analytic - 1) < 0.3, (n80, analytic)


def test_plan_of_descriptors_and_its_errors():
    from lterror.example_ladder import ladder_descriptors

    a, b = ladder_descriptors(n=12, seed=1, multiples=(1, 2))
    b = dataclasses.replace(b, name="other")
    out = plan([a, b], width=0.2, ratio=0.8)
    assert [p.name for p in out] == [a.name, "other"] and out[0].against == "other"
    assert all(p.n_for_width >= 2 and set(p.n_for_power) == {0.8, 0.95} for p in out)
    with pytest.raises(InputError, match="--ratio"):
        runs_for_power(np.ones(10) + np.arange(10), ratio=1.0)
    with pytest.raises(InputError, match="too small"):
        plan([dataclasses.replace(a, mse_per_run=a.mse_per_run[:3])])
