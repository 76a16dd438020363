"""The where-in-the-image sums of the analysis and descriptors that grow (issue 15), end to end:
``spectrum_2d`` against ``ese_mean``, the winner, bias and local maps from analysed ensembles, and
``--add-to`` (40 + 24 runs against the 64-run analysis; every mismatch refused)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import scipy.ndimage
from click.testing import CliRunner

import lterror
from lterror.analysis.grow import add_runs
from lterror.cli import main
from lterror.errors import InputError
from lterror.example import ExampleModel, write_example
from lterror.io.images import read_image, write_exr
from lterror.maps import bias_map, local_ese, radial_of_spectrum_2d, winner_map
from lterror.spectrum import annular_operator, radial_operator

BUDGET_SECONDS = 30


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    root = tmp_path_factory.mktemp("maps")
    rdir = write_example(root / "ex", runs=64, spp=4, seed=1, model=ExampleModel(width=40, height=32))
    files = sorted(p for p in rdir.iterdir() if p.suffix == ".exr")
    return root, files, root / "ex" / "reference.exr"


@pytest.mark.parametrize("region", ["center", "full"])
def test_radial_map_of_spectrum_2d_is_ese_mean(example, region):
    _, files, ref = example
    d = lterror.analyze(files[:12], reference=ref, region=region, workers=1)
    h, w = d.sdpp.shape
    op = radial_operator(h) if region == "center" else annular_operator(h, w)
    np.testing.assert_allclose(radial_of_spectrum_2d(d.spectrum_2d, op), d.ese_mean, rtol=0,
                               atol=1e-12 * np.abs(d.ese_mean).max())
    # Parseval: the mean of the spectrum is s^2 times the mse
    assert d.spectrum_2d.mean() == pytest.approx(h * w * d.mse, rel=1e-12)
    assert d.spectrum_2d.shape == (h, w) and len(d.anisotropy) == 3


def test_moments_and_bias_sums_match_the_runs(example):
    _, files, ref = example
    d = lterror.analyze(files[:10], reference=ref, workers=2)
    reg = d.region
    rows, cols = slice(reg["top"], reg["top"] + reg["height"]), slice(reg["left"], reg["left"] + reg["width"])
    y = lambda img: img[rows, cols] @ np.array([0.212671, 0.715160, 0.072169])  # noqa: E731
    yr = y(read_image(ref).astype(np.float64))
    dn = np.stack([y(read_image(f).astype(np.float64)) - yr for f in files[:10]])
    e = dn * np.sqrt(d.time_per_sample * 4)
    np.testing.assert_allclose(d.error_moment4, (e ** 4).mean(axis=0), rtol=1e-10)
    np.testing.assert_allclose(d.bias_image, dn.mean(axis=0), rtol=0, atol=1e-12 * np.abs(dn).max())
    np.testing.assert_allclose(d.bias_se, dn.std(axis=0, ddof=1) / np.sqrt(10), rtol=1e-9)


def test_winner_and_bias_maps_from_analysed_arrays():
    rng = np.random.default_rng(4)
    n, h, w = 100, 16, 32
    truth = np.full((h, w), 0.5)
    scale = np.ones((h, w))
    scale[:, : w // 2], scale[:, w // 2:] = np.sqrt(0.5), np.sqrt(2.0)
    runs_a = truth + rng.standard_normal((n, h, w)) * 0.1 * scale
    runs_b = truth + rng.standard_normal((n, h, w)) * 0.1
    runs_b[:, 4:12, 4:12] += 0.05  # a biased square
    a = lterror.analyze(runs_a, reference=truth, region="full", spp=1, seconds=1, name="A", workers=1)
    b = lterror.analyze(runs_b, reference=truth, region="full", spp=1, seconds=1, name="B", workers=1)
    r = winner_map(a, b)
    # measured per-pixel power about 0.9 (benchmarks/maps.py): a half of 256 pixels under 0.6 has
    # probability below 1e-12; the biased square only helps A there
    assert np.mean(r.winner[:, :16] == 1) >= 0.6 and np.mean(r.winner[:, 20:] == -1) >= 0.6
    assert 0.25 < r.share_a < 0.6 and 0.25 < r.share_b < 0.6
    biased = bias_map(b)
    inside = biased.significant[4:12, 4:12]
    assert np.mean(inside == 1) >= 0.9  # t = 5 per pixel: all found but with probability < 1e-6
    # false discoveries: about 0.05 * 64 * 448 / 512 = 2.8 expected (BH); 11 or more has probability ~1e-4
    assert np.sum(biased.significant != 0) - np.sum(inside != 0) <= 10
    assert not np.any(bias_map(a).significant[8:, 16:])  # unbiased; P(any of 128) <= 5 %: seed fixed
    with pytest.raises(InputError, match="without a reference"):
        bias_map(lterror.analyze(runs_a[:8], spp=1, seconds=1, workers=1))


def test_local_ese_locates_the_correlated_tile():
    rng = np.random.default_rng(8)
    n, s = 16, 64
    runs = rng.standard_normal((n, s, s)) * 0.1
    for k in range(n):
        blob = scipy.ndimage.gaussian_filter(rng.standard_normal((s, s)), 3, mode="wrap") * 1.2
        runs[k, 32:48, 0:16] = blob[32:48, 0:16]
    d = lterror.analyze(runs + 1.0, reference=np.ones((s, s)), spp=1, seconds=1, tiles=4, workers=1)
    local = local_ese(d)
    assert d.tiles == 4 and local.ratio.shape == (4, 4)
    assert np.unravel_index(np.argmax(local.ratio), (4, 4)) == (2, 0)
    assert local.ratio[2, 0] > 10 and np.all(np.delete(local.ratio.ravel(), 8) < 2)
    assert lterror.analyze(runs[:4] + 1.0, spp=1, seconds=1, tiles=0).tile_ese is None
    with pytest.raises(InputError, match="smaller than 8x8"):
        lterror.analyze(runs[:4] + 1.0, spp=1, seconds=1, tiles=16)


def _npz_json(folder, stem="ex"):
    with np.load(folder / f"{stem}.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, json.loads((folder / f"{stem}.json").read_text())


def test_add_to_equals_the_full_analysis(example, tmp_path):
    _, files, ref = example
    lterror.analyze(files, reference=ref, name="ex", out=tmp_path / "full")
    lterror.analyze(files[:40], reference=ref, name="ex", out=tmp_path / "grown")
    add_runs(tmp_path / "grown" / "ex.json", files[40:])
    full, full_meta = _npz_json(tmp_path / "full")
    grown, grown_meta = _npz_json(tmp_path / "grown")
    assert sorted(full) == sorted(grown) and any(k.startswith("state_") for k in full)
    assert full.pop("commit_token") != grown.pop("commit_token")  # each save's own
    for key, x in full.items():
        y = grown[key]
        assert x.shape == y.shape, key
        scale = np.nanmax(np.abs(x)) if x.size else 0.0
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-12 * scale, equal_nan=True, err_msg=key)
    assert grown_meta["runs"] == full_meta["runs"] and grown_meta["n"] == 64
    for key in ("mse", "mse_ci95", "bias2_ci95", "mse_corrected", "tail_index", "label", "anisotropy"):
        assert json.dumps(grown_meta[key])[:12] == json.dumps(full_meta[key])[:12], key
    assert grown_meta["mse_ci95"] == pytest.approx(full_meta["mse_ci95"], rel=1e-12)


def test_add_to_twice_keeps_the_curves_and_the_state_compact(example, tmp_path):
    """The curve sums are kept as one plane up to the last bin plus the points before it: grown
    twice (40, 52, 64 runs), the curves equal the full analysis's and the state holds one bin."""
    _, files, ref = example
    lterror.analyze(files, reference=ref, name="ex", out=tmp_path / "full")
    lterror.analyze(files[:40], reference=ref, name="ex", out=tmp_path / "grown")
    add_runs(tmp_path / "grown" / "ex.json", files[40:52])
    add_runs(tmp_path / "grown" / "ex.json", files[52:])
    full, _ = _npz_json(tmp_path / "full")
    grown, _ = _npz_json(tmp_path / "grown")
    assert grown["state_bin_sum_d"].shape[0] == 1 and len(grown["state_curve_k"]) == len(full["mse_vs_n_k"]) - 1
    for key in ("mse_vs_n_k", "mse_vs_n_proxy", "mse_vs_n_naive", "state_bin_sum_d", "state_curve_proxy"):
        scale = np.max(np.abs(full[key]))
        np.testing.assert_allclose(grown[key], full[key], rtol=0, atol=1e-12 * scale, err_msg=key)


def test_add_to_refuses_every_mismatch(example, tmp_path):
    root, files, ref = example
    lterror.analyze(files[:8], reference=ref, name="ex", out=tmp_path)
    desc = tmp_path / "ex.json"
    new = files[8:12]
    other_ref = tmp_path / "other.exr"
    img = read_image(ref)
    img[0, 0, 0] += 1.0
    write_exr(other_ref, img)
    small = tmp_path / "small"
    write_example(small, runs=2, spp=4, seed=9, model=ExampleModel(width=24, height=32))
    same_seeds = tmp_path / "again"
    write_example(same_seeds, runs=10, spp=4, seed=1, model=ExampleModel(width=40, height=32))
    cases = [
        (dict(runs=new, reference=other_ref), "not the one it was analysed against"),
        (dict(runs=new, region="full"), "--region"),
        (dict(runs=new, relative=True), "--relative"),
        (dict(runs=new, channels="RGB"), "--channels"),
        (dict(runs=new, tiles=2), "--tiles"),
        (dict(runs=new, name="another"), "the algorithm must be the same"),
        (dict(runs=sorted((small / "runs").glob("*.exr"))), "the same size and channels"),
        (dict(runs=[files[3], *new]), "already one of its runs"),
        (dict(runs=sorted((same_seeds / "runs").glob("*.exr"))[:1]), "has seed 100000"),
    ]
    before = desc.read_bytes()
    for kwargs, message in cases:
        with pytest.raises(InputError, match=message):
            add_runs(desc, **kwargs)
    assert desc.read_bytes() == before  # nothing written on a refusal
    # the reference file itself replaced after the analysis
    moved = tmp_path / "moved"
    shutil.copytree(root / "ex", moved, ignore=shutil.ignore_patterns("runs"))
    lterror.analyze(files[:8], reference=moved / "reference.exr", name="ex", out=moved / "d")
    write_exr(moved / "reference.exr", img)
    with pytest.raises(InputError, match="content differs"):
        add_runs(moved / "d" / "ex.json", new)


def test_add_to_without_a_reference(example, tmp_path):
    _, files, _ = example
    runs = tmp_path / "runs"
    runs.mkdir()
    for f in files[:12]:
        shutil.copy(f, runs / f.name)
    copies = sorted(runs.glob("*.exr"))
    lterror.analyze(copies[:8], spp=4, seconds=0.05, name="ex", out=tmp_path / "d")
    lterror.analyze(copies, spp=4, seconds=0.05, name="ex", out=tmp_path / "full")
    with pytest.warns(lterror.LterrorWarning, match="read again"):
        add_runs(tmp_path / "d" / "ex.json", copies[8:], spp=4, seconds=0.05)
    a, _ = _npz_json(tmp_path / "d")
    b, _ = _npz_json(tmp_path / "full")
    np.testing.assert_allclose(a["sdpp"], b["sdpp"], rtol=1e-12)
    copies[0].unlink()
    with pytest.raises(InputError, match="no reference, so its mean"):
        add_runs(tmp_path / "full" / "ex.json", [files[20]])


def test_cli_add_to_and_plot_winner(example, tmp_path):
    _, files, ref = example
    lterror.analyze(files[:20], reference=ref, name="ex", out=tmp_path)
    lterror.analyze(files[20:40], reference=ref, name="other", out=tmp_path)
    runner = CliRunner()
    res = runner.invoke(main, ["analyze", *map(str, files[40:50]), "--add-to", str(tmp_path / "ex.json")])
    assert res.exit_code == 0, res.output
    assert lterror.load(tmp_path / "ex.json").n == 30
    res = runner.invoke(main, ["analyze", str(files[50]), "--add-to", str(tmp_path / "ex.json"), "--region", "full"])
    assert res.exit_code == 2 and "--region" in res.output and "Traceback" not in res.output
    res = runner.invoke(main, ["plot", "winner", str(tmp_path / "ex.json"), str(tmp_path / "other.json"),
                               "--out", str(tmp_path / "w.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "w.png").stat().st_size > 1000 and "better in" in res.output


def test_add_to_refuses_another_algorithm_of_a_study(tiny_study, tmp_path):
    # the suite's real Mitsuba study: "pt" (independent sampler) and "pt <i>ld</i>" (ldsampler)
    from lterror.studydir import StudyDir

    runs = StudyDir(tiny_study).runs
    pt = sorted(p for p in runs.rglob("*.exr") if p.parent.name == "pt")
    ld = sorted(p for p in runs.rglob("*.exr") if p.parent.name != "pt")
    assert len(pt) == len(ld) == 8
    ref = tmp_path / "ref.exr"
    write_exr(ref, np.mean([read_image(p) for p in pt], axis=0).astype(np.float32))
    lterror.analyze(pt[:5], reference=ref, name="pt", out=tmp_path)
    with pytest.raises(InputError, match="the algorithm must be the same"):
        add_runs(tmp_path / "pt.json", ld[:2])
    assert add_runs(tmp_path / "pt.json", pt[5:]).n == 8


def test_add_to_when_old_runs_are_gone(example, tmp_path):
    _, files, ref = example
    old, new = tmp_path / "old", tmp_path / "new"
    old.mkdir()
    new.mkdir()
    for f in files[:8]:
        shutil.copy(f, old / f.name)
    truth = read_image(ref)
    for f in files[8:14]:  # runs with three times the error: all worse than every old run
        write_exr(new / f.name, (truth + 3.0 * (read_image(f) - truth)).astype(np.float32))
    copies = sorted(old.glob("*.exr"))
    first = lterror.analyze(copies, reference=ref, spp=4, seconds=0.2, name="ex", out=tmp_path)
    for f in copies:
        f.unlink()
    grown = add_runs(tmp_path / "ex.json", sorted(new.glob("*.exr")), spp=4, seconds=0.2)
    assert grown.n == 14
    stored = {int(j) for j in first.run_errors_index}
    # best: the old best (kept); median: the old run ranked 7th of 8 (not kept, gone); worst: new
    ranks = np.argsort(grown.mse_per_run, kind="stable")
    assert int(ranks[0]) in stored and int(ranks[6]) < 8 and int(ranks[6]) not in stored and ranks[-1] >= 8
    for j, image in zip(grown.run_errors_index, grown.run_errors):
        assert np.isfinite(image).all() == (j >= 8 or j in stored)
        assert np.isnan(image).all() == (j < 8 and j not in stored)
    assert len(grown.run_errors_missing) == 1 and copies[int(ranks[6])].name in grown.run_errors_missing[0]
    assert lterror.load(tmp_path / "ex.json").run_errors_missing == grown.run_errors_missing
