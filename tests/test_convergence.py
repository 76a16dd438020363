"""The convergence rate per band on synthetic ladders with known rates, its split with a
reference, time to target, RATES.json, the command line and the report's ladder section."""

from __future__ import annotations

import dataclasses
import json
import numpy as np
import pytest

import lterror
from lterror.convergence import band_slices, fit_rate
from lterror.errors import InputError
from lterror.example_ladder import LADDER_RATES, ladder_descriptors
from lterror.target import time_to_target



def _cli(*args):
    from click.testing import CliRunner

    from lterror.cli import main

    return CliRunner().invoke(main, [str(a) for a in args])


def test_fit_rate_recovers_an_exact_power_law():
    t = np.array([1.0, 2.0, 4.0, 8.0])
    p = np.stack([3.0 * t ** -0.4, 0.5 * t ** -1.3], axis=1)
    log_c, alpha = fit_rate(t, p)
    assert alpha == pytest.approx([0.4, 1.3]) and np.exp(log_c) == pytest.approx([3.0, 0.5])
    assert band_slices(16) == {"low": (1, 6), "mid": (6, 11), "high": (11, 16)}


def test_known_band_rates_lie_in_their_intervals():
    """Three seeds x three bands, N = 16: at most 2 of the 9 intervals may miss their true rate.
    The measured coverage is about 0.94 (docs/convergence.md), so a correct fit fails this with
    probability about 1.6 % (binomial: P(3 or more misses of 9) at p = 0.06)."""
    misses = []
    for seed in (1, 2, 3):
        fit = lterror.convergence(ladder_descriptors(n=16, seed=seed), seed=seed).fits[0]
        for band, truth in LADDER_RATES.items():
            f = fit.bands[band]
            assert abs(f.alpha - truth) < 0.25, (band, f.alpha)  # over 4 standard errors off: a wrong fit
            if not f.alpha_ci95[0] <= truth <= f.alpha_ci95[1]:
                misses.append((seed, band, f.alpha, f.alpha_ci95))
    assert len(misses) <= 2, misses


def test_the_interval_shrinks_as_n_grows():
    """The same seed at N = 8 and 32: every band's interval narrower (about half as wide)."""
    small = lterror.convergence(ladder_descriptors(n=8, seed=5)).fits[0]
    large = lterror.convergence(ladder_descriptors(n=32, seed=5)).fits[0]
    for band in ("low", "mid", "high"):
        w8 = np.diff(small.bands[band].alpha_ci95)[0]
        w32 = np.diff(large.bands[band].alpha_ci95)[0]
        assert w32 < 0.8 * w8, (band, w8, w32)


def test_with_a_reference_the_variance_and_the_squared_bias_are_fitted_apart():
    """A squared bias falling as T^-0.5 in the low band beside the three noise components: the
    variance parts keep their rates, the bias part has its own. Seed fixed; the bias part's
    jackknife interval (about +-0.3 here) covers 0.5."""
    ds = ladder_descriptors(n=16, seed=7, reference=True, bias=0.5, bias_alpha=0.5)
    fit = lterror.convergence(ds).fits[0]
    assert fit.with_reference and fit.parts is not None
    for band, truth in LADDER_RATES.items():
        lo, hi = fit.parts["variance"][band].alpha_ci95
        assert lo <= truth <= hi, (band, fit.parts["variance"][band])
    bias = fit.parts["bias2"]["low"]
    assert bias.alpha_ci95[0] <= 0.5 <= bias.alpha_ci95[1], bias
    assert any("squared bias of low frequencies" in v for v in fit.verdicts())


def test_a_biased_algorithm_without_reference_is_named():
    ds = [dataclasses.replace(d, study_facts={"facts": [{"integrator": "vcm", "consistent_biased": True}]})
          for d in ladder_descriptors(n=4, seed=1)]
    fit = lterror.convergence(ds).fits[0]
    assert any("biased but consistent" in n and "invisible" in n for n in fit.notes)


def test_no_ladder_and_old_descriptors_are_named_errors():
    d = ladder_descriptors(n=4, seed=1)[0]
    with pytest.raises(InputError, match="no budget ladder"):
        lterror.convergence([d])
    old = [dataclasses.replace(x, ese_runs=None) for x in ladder_descriptors(n=4, seed=1, multiples=(1, 2))]
    with pytest.raises(InputError, match="no per-run spectra"):
        lterror.convergence(old)
    with pytest.raises(InputError, match="time = 'wall'"):
        lterror.convergence(old, time="wall")


def test_time_to_target_per_second_agrees_with_the_ladders_fit():
    """Independent Monte Carlo (every component 1/T, pixel variance 3/T) with a reference: T* from
    mse per second and from the ladder's fit have overlapping intervals (measured over 500 seeds
    in benchmarks/convergence.py, table 3: 0.974, so this fixed seed's check fails for about 3 % of
    seeds), and the per-second one contains the truth 3 / RMSE^2 = 12 s (0.938)."""
    rates = {"low": 1.0, "mid": 1.0, "high": 1.0}
    ds = ladder_descriptors(n=16, seed=11, reference=True, rates=rates)
    ladder = time_to_target(ds, target_rmse=0.5)[0]
    per_second = time_to_target(ds[:1], target_rmse=0.5)[0]
    assert (ladder.method, per_second.method) == ("ladder", "per-second")
    (a, b), (c, d) = ladder.seconds_ci95, per_second.seconds_ci95
    assert max(a, c) <= min(b, d), (ladder, per_second)
    assert c <= 12.0 <= d
    assert any("extrapolated" in n for n in ladder.notes)  # 12 s lies beyond the ladder's 1-8 s


def test_time_to_target_default_is_the_best_at_its_budget_and_ratios_to_it():
    fast = ladder_descriptors(n=8, seed=1, multiples=(1,), name="fast")[0]
    slow = dataclasses.replace(ladder_descriptors(n=8, seed=2, multiples=(1,), name="slow",
                                                  rates={"low": 0.4, "mid": 0.7, "high": 1.0})[0])
    # "slow" with four times the error power per second
    slow = dataclasses.replace(slow, name="slow", rung=None, mse=4 * fast.mse, mse_corrected=4 * fast.mse_corrected,
                               mse_corrected_ci95=tuple(4 * x for x in fast.mse_corrected_ci95))
    fast = dataclasses.replace(fast, name="fast", rung=None)
    rows = {r.name: r for r in time_to_target([fast, slow])}
    assert rows["fast"].seconds == pytest.approx(1.0)  # its own budget: 1 s per run
    assert rows["fast"].ratio == 1.0 and rows["slow"].ratio == pytest.approx(4.0)
    with pytest.raises(InputError, match="target-rmse"):
        time_to_target([fast], target_rmse=-1.0)


def test_rates_json_and_the_command_line(tmp_path):
    folder = tmp_path / "descriptors"
    for d in ladder_descriptors(n=8, seed=3):
        d.save(folder)
    rates = tmp_path / "rates.json"
    res = _cli("convergence", folder, "--out", rates, "--resamples", 500)
    assert res.exit_code == 0, res.output
    assert "low frequencies converge slower than 1/T" in res.output
    data = json.loads(rates.read_text())
    fit = data["fits"][0]
    assert fit["algorithm"] == "synthetic" and [r["multiple"] for r in fit["rungs"]] == [1, 2, 4, 8]
    for band in ("low", "mid", "high"):
        assert set(fit["bands"][band]) >= {"alpha", "alpha_ci95"} and len(fit["bands"][band]["alpha_ci95"]) == 2
    res = _cli("convergence", folder, "--out", rates, "--resamples", 500)  # its own file: replaced
    assert res.exit_code == 0, res.output
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": 1}')
    res = _cli("convergence", folder, "--out", notes, "--resamples", 500)
    assert res.exit_code == 2 and "notes.json: exists and is not a rates file lterror wrote" in res.output
    assert notes.read_text() == '{"mine": 1}'
    res = _cli("compare", folder, "--target-rmse", 0.3)
    assert res.exit_code == 0, res.output
    assert "T* to target" in res.output and "(ladder)" in res.output
    res = _cli("convergence", folder / "synthetic" / "synthetic.json")
    assert res.exit_code == 2 and "no budget ladder" in res.output and "Traceback" not in res.output


def test_the_report_has_a_section_per_ladder(tmp_path):
    from lterror.report.html import report

    folder = tmp_path / "descriptors"
    for d in ladder_descriptors(n=8, seed=4, name="pt <b>"):
        d.save(folder)
    page = report(folder, out=tmp_path / "report").read_text()
    assert "Convergence of the budget ladders" in page and "Time to a target" in page
    assert "low frequencies converge slower than 1/T" in page
    assert "pt &lt;b&gt;" in page and "pt <b>" not in page  # names are escaped
    assert (tmp_path / "report" / "figures" / "00-synthetic" / "ladder-00-pt-b-rate.svg").is_file()
    assert (tmp_path / "report" / "figures" / "00-synthetic" / "ladder-00-pt-b-rungs.png").is_file()
