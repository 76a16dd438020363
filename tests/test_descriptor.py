"""The descriptor: interchange format (METHOD.md 6), label (3.12), groups (3.11), regions, channels."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import lterror
from lterror.descriptor import ARRAY_KEYS, format_number, make_label
from lterror.ensemble import ErrorAccumulator, ErrorContext, band_groups
from lterror.example import ExampleModel
from lterror.spectrum import radial_operator


def test_label_as_the_authors_print_it():
    assert make_label("MLT", rmse=6.8612, rmse_std=5.7, mean_spp=10, time_per_sample=1.9) == \
        "MLT (RMSE:6.86, s:5.7, t:10x1.9s)"
    assert format_number(1.2e5) == "1.2e5"
    assert format_number(123456789.0) == "1.23e8"
    assert format_number(1.5e-5) == "1.5e-05"


def test_band_groups_as_specified():
    one_based = [(lo + 1, hi) for lo, hi in band_groups(64)]
    assert one_based == [(1, 7), (8, 13), (14, 32), (33, 52), (53, 58), (59, 64)]
    # N = 48: edges 4.8, 9.6, 24, 38.4, 43.2 fall between ranks and round up
    assert [hi for _, hi in band_groups(48)] == [5, 10, 24, 39, 44, 48]
    assert band_groups(9)[5] == (9, 9)  # empty G6


@pytest.fixture(scope="module")
def ensemble():
    model = ExampleModel(width=40, height=24, outlier_rate=0.3)
    runs = np.stack([model.sample(s, 4) for s in range(12)])
    return model, runs


def test_save_and_load_round_trip_with_every_key(tmp_path, ensemble):
    model, runs = ensemble
    d = lterror.analyze(runs, reference=model.mean_image(), spp=4, seconds=[0.2 + 0.01 * i for i in range(12)],
                        name="PT <i>", channels="rgb", out=tmp_path)
    npz = np.load(tmp_path / "pt-i.npz")
    for key in ARRAY_KEYS + ("n", "mse", "mse_variance", "rmse", "rmse_std", "time_per_sample", "mean_spp",
                             "expected_mse_combined", "bias2"):
        assert key in npz.files, key
    meta = json.loads((tmp_path / "pt-i.json").read_text())
    for key in ("n", "mse", "mse_variance", "rmse", "rmse_std", "time_per_sample", "mean_spp",
                "expected_mse_combined", "bias2", "mse_ci95", "label", "name", "reference", "error",
                "region", "channel", "runs"):
        assert key in meta, key
    assert meta["name"] == "PT <i>" and meta["label"].startswith("PT <i> (RMSE:")
    assert meta["error"] == "absolute" and meta["channel"] == "Y" and meta["reference"] == "<array>"
    assert meta["region"] == {"mode": "center", "top": 4, "left": 12, "height": 16, "width": 16}
    assert [r["seconds"] for r in meta["runs"]] == pytest.approx([0.2 + 0.01 * i for i in range(12)])
    assert d.mse_ci95[0] <= d.mse <= d.mse_ci95[1]
    back = lterror.load(tmp_path / "pt-i.json")
    _assert_same_descriptor(back, d)
    assert back.label == d.label and back.mean_image.shape == (24, 40, 3)
    # the per-channel descriptors `save` writes beside it round-trip field by field when loaded
    # from their own files; `load` of the luminance file does not attach them (yet: issue 11 s. 1)
    assert sorted(d.channels) == ["B", "G", "R"]
    for ch, sub in d.channels.items():
        _assert_same_descriptor(lterror.load(tmp_path / f"pt-i-{ch}.json"), sub)
    if back.channels:
        assert sorted(back.channels) == sorted(d.channels)
        for ch, sub in d.channels.items():
            _assert_same_descriptor(back.channels[ch], sub)


def _assert_same_descriptor(back, d) -> None:
    """Every dataclass field of ``back`` equals ``d``'s (arrays exactly, NaN where NaN), except
    ``channels``, which the caller compares."""
    names = [f.name for f in dataclasses.fields(d) if f.name != "channels"]
    assert len(names) > 40  # all of them, not a handful
    for key in names:
        a, b = getattr(back, key), getattr(d, key)
        if key == "state" and a is not None and b is not None:  # the accumulators' arrays (issue 15)
            assert sorted(a) == sorted(b), key
            for name in a:
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"state {name}")
            continue
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            assert a is not None and b is not None, key
            a, b = np.asarray(a), np.asarray(b)
            assert a.shape == b.shape and a.dtype == b.dtype, (key, a.shape, b.shape, a.dtype, b.dtype)
            np.testing.assert_array_equal(a, b, err_msg=key)
        else:
            assert type(a) is type(b) or (isinstance(a, (int, float)) and isinstance(b, (int, float))
                                          and not isinstance(a, bool) and not isinstance(b, bool)), \
                (key, type(a), type(b))
            assert a == b, (key, a, b)


def test_empty_groups_are_nan_in_npz_and_null_in_json(tmp_path):
    runs = np.random.default_rng(0).normal(1, 0.1, size=(5, 8, 8))
    lterror.analyze(runs, spp=1, seconds=1, name="five", out=tmp_path)
    bands = np.load(tmp_path / "five.npz")["ese_bands"]
    assert np.isnan(bands[5]).all() and np.isfinite(bands[0]).all()
    meta = json.loads((tmp_path / "five.json").read_text())
    assert meta["ese_bands"][5] == [None] * 4 and meta["bias2"] is None


def test_channels_rgb_writes_one_descriptor_per_channel(tmp_path, ensemble):
    model, runs = ensemble
    d = lterror.analyze(runs, spp=4, seconds=0.2, channels="rgb", name="alg", out=tmp_path)
    assert sorted(p.name for p in tmp_path.glob("*.json")) == ["alg-B.json", "alg-G.json", "alg-R.json", "alg.json"]
    for ch in "RGB":
        meta = json.loads((tmp_path / f"alg-{ch}.json").read_text())
        assert meta["channel"] == ch
        assert d.channels[ch].mse != d.mse
    # the red channel's descriptor is the luminance descriptor of the red plane alone
    red = lterror.analyze(runs[..., :1], spp=4, seconds=0.2)
    np.testing.assert_allclose(d.channels["R"].ese_mean, red.ese_mean, rtol=1e-12)


@pytest.mark.parametrize("relative", [False, True])
@pytest.mark.parametrize("with_reference", [False, True])
@pytest.mark.parametrize("region", ["center", "full"])
def test_non_square_non_power_of_two_in_every_mode(ensemble, region, with_reference, relative):
    model, runs = ensemble
    ref = model.mean_image() if with_reference else None
    d = lterror.analyze(runs, reference=ref, relative=relative, region=region, spp=4, seconds=0.2)
    h, w = (24, 40) if region == "full" else (16, 16)
    assert d.sdpp.shape == d.covariance.shape == (h, w)
    assert d.ese_mean.shape == d.frequency.shape == (min(h, w) // 2,)
    assert np.all(np.isfinite(d.ese_mean)) and d.mse > 0
    assert d.covariance.mean() == pytest.approx(d.mse_variance, rel=1e-9)


def test_full_region_white_noise_is_flat_at_parseval_level():
    # 100 runs of 30x50 white noise (sigma 0.1): every annular bin's expectation is H W sigma^2.
    # Bins 1.. hold >= 4 spectrum entries each; relative standard error of each bin's mean over
    # 100 runs is <= 5 %, tolerance 25 % (> 5 SE; false-failure probability < 1e-5).
    rng = np.random.default_rng(5)
    runs = 1 + 0.1 * rng.standard_normal((100, 30, 50))
    d = lterror.analyze(runs, reference=np.ones((30, 50)), region="full", spp=1, seconds=1)
    assert d.frequency[1] == pytest.approx(1 / 30)
    np.testing.assert_allclose(d.ese_mean[1:], 30 * 50 * 0.01, rtol=0.25)
    assert d.ese_mean[1:].mean() == pytest.approx(30 * 50 * 0.01, rel=0.03)


def test_accumulators_merge_in_any_order():
    rng = np.random.default_rng(9)
    s = 16
    ref = rng.uniform(1, 2, (s, s))
    ctx = ErrorContext(ref, True, radial_operator(s))
    planes = [ref + rng.normal(0, 0.1, (s, s)) for _ in range(9)]
    spp = [1, 2, 4, 1, 2, 4, 1, 2, 4]
    whole = ErrorAccumulator(ctx)
    for i, p in enumerate(planes):
        whole.add(i, p, spp[i])
    parts = [ErrorAccumulator(ctx) for _ in range(3)]
    for i, p in enumerate(planes):
        parts[(i * 7) % 3].add(i, p, spp[i])
    merged = parts[2].merge(parts[0]).merge(parts[1])
    a, b = whole.finalize(0.3), merged.finalize(0.3)
    for key in ("mse", "mse_variance", "rmse_std", "variance_combined", "bias2"):
        assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-12)
    for key in ("mse_per_run", "sdpp", "covariance", "ese_mean", "ese_bands"):
        np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=1e-10,
                                   atol=1e-14 * np.nanmax(np.abs(getattr(a, key))))
    with pytest.raises(ValueError, match="counted twice"):
        merged.merge(whole)
