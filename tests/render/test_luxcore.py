"""LuxCore backend: real pyluxcore renders at tiny sizes, compared with real Mitsuba renders.

Statistical tests use fixed seeds; each states its false-failure probability.
"""

from __future__ import annotations

import numpy as np
import pytest

from lterror.errors import RenderError, StudyError
from lterror.render.luxcore import LuxCoreBackend, map_seed, settings
from lterror.scenes.model import Camera, Material, Mesh, Scene

pytest.importorskip("mitsuba")
from lterror.render.mitsuba import MitsubaBackend  # noqa: E402


def _quad(name, corners, material, emission=None):
    return Mesh(name, np.array(corners, float), np.array([[0, 1, 2], [0, 2, 3]], np.int32), material,
                emission=emission)


def emitter_card(resolution=(37, 23)) -> Scene:
    """An off-centre, asymmetric emitter facing the camera: framing, fov axis, flips."""
    mats = {"black": Material("diffuse", (0.0, 0.0, 0.0))}
    card = _quad("card", [[-1, -0.7, 0], [0.2, -0.7, 0], [0.2, 1, 0], [-1, 1, 0]], "black", (2.0, 3.0, 4.0))
    back = _quad("back", [[1.3, -1, 0], [1.6, -1, 0], [1.6, 0.2, 0], [1.3, 0.2, 0]], "black", (1.0, 0.5, 0.25))
    return Scene("card", Camera((0, 0, 5), (0, 0, 0), fov=40.0), mats, (card, back), resolution, max_depth=2)


def _luxcore(scene, algorithm, res, threads=1):
    b = LuxCoreBackend()
    b.prepare(scene, algorithm, resolution=res, threads=threads)
    return b


def _mitsuba(scene, res, max_depth=None):
    m = MitsubaBackend()
    alg = {"integrator": "path"}
    if max_depth is not None:
        alg["max_depth"] = max_depth
    m.prepare(scene, alg, resolution=res, threads=1)
    return m


def _block_stats(images, k):
    """Per-run luminance of the whole image and of k x k blocks -> (mean, standard error)."""
    y = np.array([im.mean(axis=2) for im in images], dtype=np.float64)
    n, h, w = y.shape
    b = y[:, : h // k * k, : w // k * k].reshape(n, k, h // k, k, w // k).mean(axis=(2, 4)).reshape(n, -1)
    v = np.concatenate([y.mean(axis=(1, 2))[:, None], b], axis=1)
    return v.mean(axis=0), v.std(axis=0, ddof=1) / np.sqrt(n)


# ------------------------------------------------------------------------------------------
# validation


@pytest.mark.parametrize("alg, words", [
    ({"integrator": "pt"}, ["integrator", "path, bdpt, vcm, lighttracer"]),
    ({"sampler": "independent"}, ["sampler", "random, sobol, metropolis"]),
    ({"integrator": "vcm", "sampler": "metropolis"}, ["vcm", "metropolis", "too bright"]),
    ({"sampler": "metropolis", "spp": 2}, ["spp", ">= 4", "mis-normalised"]),
    ({"sampler": "metropolis", "large_step_rate": 0.05, "burnin_samples": 1000}, ["burnin_samples", "cooldown"]),
    ({"sampler": "metropolis", "large_step_rate": 1.5}, ["large_step_rate", "[0, 1]"]),
    ({"sampler": "metropolis", "cooldown_check": 1}, ["cooldown_check", "true, false"]),
    ({"sampler": "metropolis", "burnin_samples": 2_000_000, "burnin_max_samples": 1_000_000},
     ["burnin_max_samples", ">= burnin_samples (2000000)"]),
    ({"sampler": "metropolis", "max_consecutive_reject": 0}, ["max_consecutive_reject", ">= 1"]),
    ({"large_step_rate": 0.1}, ["large_step_rate", "metropolis' only"]),
    ({"alpha": 0.5}, ["alpha", "vcm' only"]),
    ({"integrator": "vcm", "alpha": 1.0}, ["alpha", "(0, 1)"]),
    ({"integrator": "vcm", "light_paths": 0}, ["light_paths"]),
    ({"max_depth": 1}, ["max_depth", ">= 2"]),
    ({"integrator": "bdpt", "max_depth": -1}, ["max_depth", "finite"]),
    ({"integrator": "bdpt", "rr_depth": 3}, ["rr_depth", "biased"]),
])
def test_validate_names_key_and_allowed_values(alg, words):
    with pytest.raises(StudyError) as exc:
        LuxCoreBackend.validate({"name": "x", "renderer": "luxcore", **alg})
    for w in words:
        assert w in str(exc.value)


def test_settings_fill_defaults_and_version():
    s = settings({"integrator": "path", "sampler": "metropolis", "large_step_rate": 0.05})
    assert s["engine"] == "PATHCPU" and s["large_step_rate"] == 0.05
    assert s["burnin_samples"] == 1_050_000 and s["max_consecutive_reject"] == 512
    assert s["cooldown_check"] is True and s["burnin_max_samples"] == 16_000_000
    # 0.5 is the cooldown's own rate: a twin at 0.5 could never diverge, so there is no check
    assert settings({"sampler": "metropolis", "large_step_rate": 0.5})["cooldown_check"] is False
    v = settings({"integrator": "vcm", "alpha": 0.5})
    assert v["engine"] == "BIDIRVMCPU" and v["alpha"] == 0.5 and v["light_paths"] == 16384
    assert LuxCoreBackend.version().startswith("luxcore 2.11")


def test_seed_map_keeps_distinct_seeds_distinct():
    for threads in (1, 2, 4):
        mapped = [map_seed(s, threads) for s in range(200)]
        streams = {m + i for m in mapped for i in range(threads)}  # thread i uses seed + i
        assert min(mapped) >= 1 and len(streams) == 200 * threads
    with pytest.raises(RenderError, match="32-bit"):
        map_seed(2**32, 1)


def test_threads_whose_seeds_would_overflow_are_refused_with_the_study():
    """A study's run seeds span [0, 2**31): with 1 or 2 threads per run every one maps into LuxCore's
    32-bit engine seed, with 4 about half do not (44 of the first 100 of a study), so 3 threads and
    more are refused when the study is read, not run by run in the workers."""
    from lterror.runner.seeds import run_seed
    from lterror.study import parse_study

    seeds = [run_seed(1, 0, i) for i in range(100)]
    for threads in (1, 2):
        assert all(map_seed(s, threads) + threads - 1 <= 2**32 - 1 for s in seeds + [2**31 - 2])
    assert sum(1 for s in seeds if 1 + s * 4 + 3 > 2**32 - 1) == 44
    text = ('name = "t"\nseed = 1\nruns = 2\nthreads = 4\n[[scene]]\nname = "cornell"\n[[algorithm]]\n'
            'name = "pt"\nrenderer = "luxcore"\nspp = 4\n')
    with pytest.raises(StudyError, match=r"algorithm\[0\]: threads = 4: LuxCore seeds a run's threads .* at most 2 "
                                         r"threads per run; set threads = 1 or 2"):
        parse_study(text)
    assert parse_study(text.replace("threads = 4", "threads = 2")).algorithms[0].threads == 2


# ------------------------------------------------------------------------------------------
# the image: framing, orientation, radiance units, the recorded budget


def test_framing_orientation_and_radiance_match_mitsuba():
    scene = emitter_card()
    res = (37, 23)
    lux = _luxcore(scene, {"integrator": "path", "max_depth": 2}, res).render(seed=3, spp=64)
    mit = _mitsuba(scene, res, max_depth=2).render(seed=3, spp=64)
    assert lux.image.shape == mit.image.shape == (23, 37, 3)
    # coverage profiles along both axes: an x mirror, a y flip, the wrong fov axis or a one-pixel
    # offset each move an edge by >= 1 pixel, i.e. change some profile entry by ~20 (2 x rows)
    for axis in (0, 1):
        diff = np.abs(lux.image.sum(axis=axis) - mit.image.sum(axis=axis)).max()
        assert diff < 0.25 * lux.image.shape[axis], (axis, diff)
    # directly seen emitters give their radiance (no gain, no normalisation)
    inside = lux.image[10, 16]
    assert np.allclose(inside, (2.0, 3.0, 4.0))
    assert lux.threads == 1
    assert abs(lux.extra["spp_exact"] - lux.spp) <= 0.5 and lux.spp >= 64
    assert lux.extra["spp_requested"] == 64 and lux.extra["renderer_seed"] == map_seed(3, 1)


# ------------------------------------------------------------------------------------------
# cross-renderer agreement


@pytest.fixture(scope="module")
def builtin():
    scenes = pytest.importorskip("lterror.scenes")
    return scenes.builtin_scene


CROSS_RES = (24, 24)
CROSS_ALGORITHMS = ({"integrator": "path"}, {"integrator": "bdpt"},
                    {"integrator": "path", "sampler": "metropolis", "large_step_rate": 0.5, "burnin_samples": 0})


def _luxcore_runs(scene_name, alg, seeds, spp):
    """Render ``seeds`` of a built-in scene with LuxCore (one thread); a worker-process task."""
    from lterror.scenes import builtin_scene

    b = _luxcore(builtin_scene(scene_name), alg, CROSS_RES)
    return [b.render(seed=s, spp=spp).image for s in seeds]


@pytest.mark.slow
@pytest.mark.parametrize("scene_name, runs, mit_spp, lux_spp, power", [
    ("cornell", 8, 512, (512, 256, 512), 0.04),  # lux_spp: path, bdpt, path+metropolis
    ("caustic", 16, 1024, (1024, 256, 512), 0.07),
])
def test_cross_renderer_agreement(builtin, scene_name, runs, mit_spp, lux_spp, power):
    """LuxCore path, bdpt and path+metropolis vs Mitsuba path at the scene's depth.

    Compared: the image mean and 2 x 2 blocks, |difference| <= k = 4.5 standard errors (measured
    from the runs of both renderers). With the standard errors estimated from the runs the
    statistic is Student-t rather than Gaussian (Welch, about 2 (runs - 1) degrees of freedom):
    per comparison a false failure is about 5e-4 at 8 runs (cornell, 14 dof) and 1e-4 at 16
    runs (caustic, 30 dof), about 1e-5 in the Gaussian limit; with 5 values x 3 algorithms per
    scene about 5e-3 in total (heavy-tailed caustic noise raises that a little).

    The tolerance itself must stay tight (asserted on the image mean): measured 1.9 / 1.8 / 3.2 %
    of the mean on cornell (path / bdpt / metropolis; 0.6-5.7 % on the blocks), bound 4 %; it was
    3.8 / 4.3 / 6.1 % at a quarter of the budget. Caustic, whose path-traced caustic is heavy-tailed, gets 16 runs
    and 4x the spp of the old 8 x 256 (2x for bdpt and metropolis, which were less noisy): the
    error of a mean falls with the total sample count; Mitsuba is about 7x cheaper per sample than
    LuxCore path, and LuxCore's runs are split over two worker processes. Measured tolerance on
    its image mean 3.6 / 3.0 / 4.8 % (path / bdpt / metropolis; it was up to 12 % at 8 x 256);
    bound 7 %. Twice the caustic budget (2.5 / 2.1 / 4.5 %, 54 s) shows a small systematic
    deviation of the metropolis sampler (its top-left block 3-4 % darker than Mitsuba's, z = -3 to
    -4.4 in three ensembles, with or without a burn-in; the image mean agrees): a LuxCore effect,
    documented in docs/luxcore.md, inside this test's 4.5-sigma tolerance at this budget.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    scene = builtin(scene_name)
    # LuxCore in two spawned processes (one thread each: a seed reproduces only single-threaded;
    # spawn, since this process already holds Mitsuba's thread pool) while Mitsuba renders here
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = [[pool.submit(_luxcore_runs, scene_name, alg, range(h, runs, 2), n) for h in (0, 1)]
                for alg, n in zip(CROSS_ALGORITHMS, lux_spp)]
        ref = _mitsuba(scene, CROSS_RES)
        rm, rs = _block_stats([ref.render(seed=1000 + i, spp=mit_spp).image for i in range(runs)], 2)
        images = [[im for f in fs for im in f.result()] for fs in jobs]
    for alg, ims in zip(CROSS_ALGORITHMS, images):
        assert len(ims) == runs
        lm, ls = _block_stats(ims, 2)
        tol = 4.5 * np.sqrt(ls**2 + rs**2)
        assert tol[0] < power * rm[0], (alg, "noise too large for a meaningful test", tol[0] / rm[0])
        bad = np.abs(lm - rm) > tol
        assert not bad.any(), (alg, (lm / rm).round(4), (tol / rm).round(4))


@pytest.mark.slow
@pytest.mark.parametrize("scene_name, runs, spp, power", [
    ("bottle", 16, 256, 0.04),
    ("bathroom", 12, 256, 0.03),
])
def test_paper_scenes_agree_with_mitsuba(builtin, scene_name, runs, spp, power):
    """The paper's bottle and bathroom (issue 18): LuxCore ``path`` vs Mitsuba ``path`` at the scene's
    depth (16 and 12), ``runs`` x ``spp`` each at 24x24. Compared as test_cross_renderer_agreement
    does: the image mean and 2 x 2 blocks within k = 4.5 standard errors measured from the runs
    of both renderers: per value a false failure of about 1e-4 (bottle, Student-t with 30 dof) and
    3e-4 (bathroom, 22 dof), with 5 values about 5e-4 / 1.5e-3 per scene (the bottle's caustic is
    heavy-tailed, which raises that a little).

    This covers the new material translations: the nested dielectrics (``exterior_ior``: the
    bottle's glass/liquid wall and the liquid's surface) and the ``glossy`` blend of the tiles and
    the basin, and the mirror. Measured on three ensembles each (seed offsets 0, 100, 200):
    LuxCore / Mitsuba on the image mean 0.993, 1.000, 0.998 (bottle; tolerance 2.1-2.3 %) and
    1.000, 0.998, 0.995 (bathroom; tolerance 1.3-1.7 %), every block within |z| < 2.4. Time: 19 s
    and 16 s at a load of 11 on the 2 cores (125 s and 76 s at a load of 25).
    The bathroom's light strip keeps 0.1 from every wall:
    3 cm from the back wall, LuxCore was 1.2-3.5 % brighter (z = 2 to 4.6 in five ensembles) and the
    noise four times larger; the noise bound ``power`` guards the tolerance (asserted on the mean).
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    scene = builtin(scene_name)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = [pool.submit(_luxcore_runs, scene_name, {"integrator": "path"}, range(h, runs, 2), spp)
                for h in (0, 1)]
        ref = _mitsuba(scene, CROSS_RES)
        rm, rs = _block_stats([ref.render(seed=1000 + i, spp=spp).image for i in range(runs)], 2)
        ims = [im for f in jobs for im in f.result()]
    assert len(ims) == runs
    lm, ls = _block_stats(ims, 2)
    tol = 4.5 * np.sqrt(ls**2 + rs**2)
    assert tol[0] < power * rm[0], ("noise too large for a meaningful test", tol[0] / rm[0])
    assert not (np.abs(lm - rm) > tol).any(), ((lm / rm).round(4), (tol / rm).round(4))


def _lighttracer_runs(scene_name, seeds, spp):
    from lterror.scenes import builtin_scene

    b = _luxcore(builtin_scene(scene_name), {"integrator": "lighttracer", "max_depth": 3}, CROSS_RES)
    return [b.render(seed=s, spp=spp).image for s in seeds]


@pytest.mark.slow
def test_lighttracer_agrees_with_mitsuba_without_visible_emitters(builtin):
    """LuxCore LIGHTCPU (``integrator = "lighttracer"``) against Mitsuba ``path`` with
    ``hide_emitters`` on cornell at ``max_depth = 3``: LIGHTCPU never renders emitters seen
    directly and its ``light.maxdepth = max_depth - 1`` gives Mitsuba's path lengths. Depth 3,
    not the scene's 8, so that the depth mapping is tested: measured LuxCore/Mitsuba 0.996-1.000
    on the mean and blocks (tolerance 0.8-2.9 %), against Mitsuba at depth 2 1.30-1.63 and at
    depth 4 0.86-0.87 (at the scene's depth 8, depth 7 is within 1 %). Image mean and 2 x 2
    blocks within k = 4.5 measured standard errors, 8 runs each: false failure about 5e-4 per
    value (Student-t, 14 dof), about 3e-3 over the 5 values."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    import mitsuba as mi

    from lterror.render.mitsuba import mitsuba_dict

    runs = 8
    scene = builtin("cornell")
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = [pool.submit(_lighttracer_runs, "cornell", range(h, runs, 2), 64) for h in (0, 1)]
        _mitsuba(scene, CROSS_RES)  # selects the variant
        d = mitsuba_dict(scene, spp=128, resolution=CROSS_RES, max_depth=3)
        d["integrator"]["hide_emitters"] = True
        mscene = mi.load_dict(d)
        ref = [np.array(mi.render(mscene, seed=2000 + i, spp=128)) for i in range(runs)]
        ims = [im for f in jobs for im in f.result()]
    rm, rs = _block_stats(ref, 2)
    lm, ls = _block_stats(ims, 2)
    tol = 4.5 * np.sqrt(ls**2 + rs**2)
    assert tol[0] < 0.08 * rm[0], ("noise too large for a meaningful test", tol[0] / rm[0])
    assert not (np.abs(lm - rm) > tol).any(), ((lm / rm).round(4), (tol / rm).round(4))


@pytest.mark.slow
def test_rough_conductor_close_to_mitsuba(builtin):
    """The rough conductor (``torus`` with ``material = "glossy"``: GGX, alpha 0.15) in LuxCore
    (``metal2``, ``uroughness = alpha``, a ``fresnelcolor`` texture) against Mitsuba's
    ``roughconductor`` (``material = none``), LuxCore ``path`` vs Mitsuba ``path``, 8 runs x 256 spp
    at 32x32 each. The translation is not exact: LuxCore's Fresnel term rises to 1 at grazing angles
    where Mitsuba's tint stays constant, and its shadowing is Schlick's, so a bias of 1.0-1.6 % on
    the mean and 2 x 2 blocks was measured (beyond the noise). Asserted: within that known bias
    allowance (3 %) plus k = 4.5 measured standard errors (false failure about 5e-4 per value at
    14 dof). A wrong roughness mapping fails by far: uroughness = alpha**2 measured 1.18-1.44,
    alpha doubled 0.79-0.87."""
    res = (32, 32)
    scene = builtin("torus", material="glossy")
    lux = _luxcore(scene, {"integrator": "path"}, res)
    lm, ls = _block_stats([lux.render(seed=s, spp=256).image for s in range(8)], 2)
    mit = _mitsuba(scene, res)
    mm, ms = _block_stats([mit.render(seed=100 + s, spp=256).image for s in range(8)], 2)
    allowed = 0.03 * mm + 4.5 * np.sqrt(ls**2 + ms**2)
    assert not (np.abs(lm - mm) > allowed).any(), ((lm / mm).round(4), (allowed / mm).round(4))


# ------------------------------------------------------------------------------------------
# vcm: biased but consistent


@pytest.mark.slow
def test_vcm_bias_shrinks_with_passes(builtin):
    """Squared bias (METHOD.md 4: mean-image error minus its variance part) of 4 x 4 blocks
    against a path-traced reference, at 4 and 32 passes; alpha 0.5 and a large start radius
    make the bias visible. The bias at 4 passes is many noise levels above that at 32 (measured
    ratio ~ 10), so a false failure needs a > 4-sigma fluctuation: below 1e-4."""
    scene = builtin("cornell")
    res = (16, 16)
    ref = _luxcore(scene, {"integrator": "path"}, res)
    ref_img = np.mean([ref.render(seed=500 + i, spp=256).image for i in range(4)], axis=0).mean(axis=2)

    def bias2(passes, runs):
        b = _luxcore(scene, {"integrator": "vcm", "alpha": 0.5, "start_radius": 0.05, "light_paths": 256}, res)
        ys = np.array([b.render(seed=i, spp=passes).image.mean(axis=2) for i in range(runs)])
        bl = ys.reshape(runs, 4, 4, 4, 4).mean(axis=(2, 4))
        rb = ref_img.reshape(4, 4, 4, 4).mean(axis=(1, 3))
        var_part = bl.var(axis=0, ddof=1).mean() / runs
        return ((bl.mean(axis=0) - rb) ** 2).mean() - var_part, b

    early, _ = bias2(4, 6)
    late, b = bias2(32, 6)
    assert early > 0 and late < 0.5 * early, (early, late)
    r = b.render(seed=99, spp=4)
    assert r.extra["alpha"] == 0.5 and r.extra["start_radius"] == 0.05 and r.extra["light_paths"] == 256


# ------------------------------------------------------------------------------------------
# metropolis: the large-step rate takes effect


def _low_high(ese) -> float:
    """ESE low-to-high-frequency ratio: mean over r in [1, 8] over mean over the upper half."""
    ese = np.asarray(ese, dtype=np.float64)
    return float(ese[1:9].mean() / ese[len(ese) // 2:].mean())


def _per_run_ratios(images) -> np.ndarray:
    """Each run's own low/high ratio: its radially averaged error spectrum (METHOD.md 3.9-3.10)
    against the mean of the runs. A median over these is not set by one stuck chain, as the ESE
    mean is (the previous version of this test asserted on the ESE mean: other seeds reversed it)."""
    from lterror.ensemble import luminance
    from lterror.spectrum import radial_operator

    y = np.array([luminance(np.asarray(im, dtype=np.float64)) for im in images])
    op = radial_operator(y.shape[1])
    ref = y.mean(axis=0)
    return np.array([_low_high(op.radial_average(yy - ref)) for yy in y])


def _pssmlt_table(name: str, rate: float, *, depth: int) -> str:
    """A study's ``[[algorithm]]`` for LuxCore path + metropolis at ``rate``, 14 spp; rate 0.5
    without a burn-in (it is the cooldown's own rate), the others with the checked default."""
    burnin = "burnin_samples = 0\n" if rate == 0.5 else ""
    return (f'[[algorithm]]\nname = "{name}"\nrenderer = "luxcore"\nintegrator = "path"\n'
            f'sampler = "metropolis"\nlarge_step_rate = {rate}\n{burnin}max_depth = {depth}\nspp = 14\n')


RATE_STUDY = """
name = "rates"
seed = 7
runs = 2
resolution = [64, 64]
[[scene]]
name = "caustic"
"""


@pytest.mark.slow
def test_metropolis_large_step_rates_run_and_are_recorded(tmp_path):
    """Large-step rates 0.5, 0.05 and 0 through the runner (a study, two worker processes, one
    thread per run): all three run, the manifest records each run's rate and burn-in; for 0.05 and
    0 the burn-in went on until the cooldown check saw the twin chain diverge (so the requested
    rate is the one in effect for the whole run: test_cooldown_check_makes_the_large_step_rate_real)
    and is counted in the run's seconds, the twin's time is not; rate 0.5 runs without one (it is
    the cooldown's own rate). Caustic at depth 5, 64x64, 14 spp, 2 runs per rate.

    The ordering of the ESE ratio over all three rates needs about 50 runs per rate at the
    issue's setup and is measured by benchmarks/metropolis_rates.py (docs/luxcore.md); the part a
    small test can show is test_ese_sees_that_rate_0_makes_no_large_steps."""
    from lterror.io.images import read_image
    from lterror.manifest import Manifest
    from lterror.render.luxcore import DIVERGED
    from lterror.runner import generate

    rates = (0.5, 0.05, 0.0)
    algs = "".join(_pssmlt_table(f"r{rate}", rate, depth=5) for rate in rates)
    toml = tmp_path / "study.toml"
    toml.write_text(RATE_STUDY + algs)
    summary = generate(toml, out=tmp_path / "study", workers=2, progress=False)
    assert summary.ok, summary.format()
    with Manifest(tmp_path / "study") as m:
        for rate in rates:
            rows = m.runs(algorithm=f"r{rate}")
            assert len(rows) == 2
            for r in rows:
                x = r["extra"]
                assert x["large_step_rate"] == rate, x
                if rate == 0.5:
                    assert x["burnin_samples"] == 0 and x["burnin_seconds"] == 0 and not x["cooldown_check"]
                    continue
                div = x["cooldown_divergence"]
                assert x["burnin_samples"] == 1_050_000 and x["burnin_spp"] * 64**2 >= 1_050_000, x
                assert x["cooldown_checks"] == len(div) and div[-1] > DIVERGED, x
                assert all(d < DIVERGED for d in div[:-1]), x
                assert r["seconds"] >= x["burnin_seconds"] > 0 and x["cooldown_check_seconds"] > 0
            images = [read_image(tmp_path / "study" / r["path"]) for r in rows]
            assert all(np.isfinite(im).all() and im.mean() > 0 for im in images)
            ratios = _per_run_ratios(images)
            assert np.isfinite(ratios).all() and (ratios > 0).all(), (rate, ratios)


@pytest.mark.slow
def test_ese_sees_that_rate_0_makes_no_large_steps(tmp_path):
    """The requested rate as the method sees it: without large steps (rate 0, after the checked
    burn-in) a chain explores by small mutations alone, its error is correlated over image regions,
    and the ESE mean's low/high-frequency ratio is well above rate 0.5's (near-white).

    Two studies through the runner: cornell, depth 3, 64x64, 14 spp; rate 0.5 with N = 40 (cheap:
    no burn-in), rate 0 with N = 12. Measured on 70 runs per rate from 7 other study seeds, the
    pooled ratios are 1.39 (0.5), 1.34 (0.05) and 2.57 (0); over 2000 random subsets of this test's
    sizes the log of ratio(0) / ratio(0.5) has mean 0.61 and sd 0.145 (smallest 0.135), so a false
    failure needs a 4-sigma fluctuation: about 2e-5. Rate 0.05 is not asserted against 0.5: on
    this diffuse scene the two are equal within the noise; at the issue's setup (caustic, 128x128)
    the benchmark separates them with N = 100."""
    from lterror.analysis import analyze_study
    from lterror.runner import generate

    ratios = {}
    for rate, runs, seed in ((0.5, 40, 31), (0.0, 12, 32)):
        toml = tmp_path / f"rate-{rate}.toml"
        toml.write_text(f'name = "rate {rate}"\nseed = {seed}\nruns = {runs}\nresolution = [64, 64]\n'
                        '[[scene]]\nname = "cornell"\n' + _pssmlt_table(f"pssmlt {rate}", rate, depth=3))
        summary = generate(toml, out=tmp_path / f"study-{rate}", workers=2, progress=False)
        assert summary.ok, summary.format()
        (d,) = analyze_study(tmp_path / f"study-{rate}", progress=False)
        assert d.n == runs
        ratios[rate] = _low_high(d.ese_mean)
    assert ratios[0.0] > ratios[0.5], ratios


@pytest.mark.slow
def test_cooldown_check_makes_the_large_step_rate_real(builtin):
    """The burn-in's cooldown check, against the failure it exists for. Cornell at depth 3, 32x32, seed 5, whose cooldown measured here
    ends near 1.5 M samples, at LuxCore's third test (one thread: the chain, and so its end, is
    deterministic; most seeds end at the second test, near 1 M).
    32x32 at 64 spp: the run (65 k samples) is long against the pause overshoot (the two sessions
    start their runs a few hundred samples apart in the same random stream).

    - Unchecked 1.05 M-sample burn-in: the run at rate 0.05 is the run at rate 0.5 (same seed, same
      burn-in), pixel for pixel to the halt's overshoot, because the cooldown is not over: the
      requested rate has not taken effect.
    - Checked: the burn-in goes on to 1.55 M, every test before the last saw the twin chain still
      equal (difference < DIVERGED), the last saw it diverge; the run now differs from the rate-0.5
      run; the twin's time is recorded and kept out of the run's seconds.
    - A cooldown that outlasts ``burnin_max_samples`` is an error that says what to do.
    """
    from lterror.render.luxcore import DIVERGED

    scene = builtin("cornell")
    res = (32, 32)

    def backend(rate, **extra):
        return _luxcore(scene, {"integrator": "path", "sampler": "metropolis", "large_step_rate": rate,
                                "max_depth": 3, **extra}, res)

    def rel_diff(a, b):
        return float(np.abs(a - b).mean() / np.abs(a).mean())

    at_05 = backend(0.5, burnin_samples=1_050_000).render(seed=5, spp=64).image
    unchecked = backend(0.05, burnin_samples=1_050_000, cooldown_check=False).render(seed=5, spp=64)
    assert "cooldown_checks" not in unchecked.extra
    assert rel_diff(unchecked.image, at_05) < 0.02, rel_diff(unchecked.image, at_05)

    t = __import__("time").perf_counter()
    checked = backend(0.05).render(seed=5, spp=64)
    wall = __import__("time").perf_counter() - t
    x = checked.extra
    div = x["cooldown_divergence"]
    assert x["cooldown_checks"] == len(div) >= 2, x
    assert all(d < DIVERGED for d in div[:-1]) and div[-1] > DIVERGED, div
    samples = x["burnin_spp"] * 32 * 32
    assert 1_050_000 + 500_000 * (len(div) - 1) <= samples < 1_050_000 + 500_000 * (len(div) - 1) + 20_000
    assert rel_diff(checked.image, at_05) > 0.1, rel_diff(checked.image, at_05)
    # the twin's time is kept out: the run's seconds and the twin's are disjoint parts of the call,
    # and the run's hold its setup, burn-in and render (all on the same clock, no slack)
    assert x["cooldown_check_seconds"] > 0
    assert checked.seconds + x["cooldown_check_seconds"] <= wall
    assert checked.seconds >= x["setup_seconds"] + x["burnin_seconds"] + x["render_seconds"] - 1e-9  # rounding

    with pytest.raises(RenderError) as exc:
        backend(0.05, burnin_max_samples=1_050_000).render(seed=5, spp=64)
    assert "cooldown was not over" in str(exc.value) and "burnin_max_samples" in str(exc.value)


# ------------------------------------------------------------------------------------------
# seeds


def test_runs_with_different_seeds_are_independent():
    """Residuals of two runs with different seeds (0 and 1: the clamp would merge them) are
    uncorrelated, a run with the same seed (one thread) nearly reproduces. |r| < 0.25 for 256 pixels
    of independent noise: |rank r| < 0.15 over > 500 pixels fails with probability < 1e-3."""
    from scipy.stats import spearmanr

    scene = emitter_card((32, 32))
    mats = dict(scene.materials, grey=Material("diffuse", (0.7, 0.7, 0.7)))
    floor = _quad("floor", [[-3, -1, -3], [-3, -1, 3], [3, -1, 3], [3, -1, -3]], "grey")
    wall = _quad("wall", [[-3, -3, -0.5], [3, -3, -0.5], [3, 3, -0.5], [-3, 3, -0.5]], "grey")
    from dataclasses import replace

    scene = replace(scene, materials=mats, meshes=scene.meshes + (floor, wall), max_depth=4)
    b = _luxcore(scene, {"integrator": "path"}, (32, 32))
    mean = np.mean([b.render(seed=100 + i, spp=64).image for i in range(4)], axis=0).mean(axis=2)
    a0 = b.render(seed=0, spp=4).image.mean(axis=2)
    a1 = b.render(seed=1, spp=4).image.mean(axis=2)
    again = b.render(seed=1, spp=4).image.mean(axis=2)
    mask = mean < 1.0  # the noisy, indirectly lit pixels (not the emitters)
    # rank correlation: a few pixels near emitter edges carry most of the variance
    r = spearmanr((a0 - mean)[mask], (a1 - mean)[mask])[0]
    assert mask.sum() > 500 and abs(r) < 0.15, r
    assert not np.array_equal(a0, a1)
    # one thread: the same seed nearly reproduces; the halt is polled, so a loaded machine adds a
    # few samples past the budget (measured 0.80-0.95 here), far from independent runs' ~0
    assert spearmanr((a1 - mean)[mask], (again - mean)[mask])[0] > 0.5


def test_cooldown_check_needs_one_thread(builtin):
    """The twin chain only reproduces the run's chain with one thread: more is refused, with the way out."""
    with pytest.raises(StudyError) as exc:
        _luxcore(builtin("cornell"), {"integrator": "path", "sampler": "metropolis", "large_step_rate": 0.05},
                 (8, 8), threads=2)
    assert "threads = 1" in str(exc.value) and "cooldown_check = false" in str(exc.value)
    _luxcore(builtin("cornell"), {"integrator": "path", "sampler": "metropolis", "large_step_rate": 0.05,
                                  "cooldown_check": False}, (8, 8), threads=2)
    # a study file says so when it is read, not run by run in the workers
    from lterror.study import parse_study

    text = ('name = "t"\nseed = 1\nruns = 2\nthreads = 2\n[[scene]]\nname = "cornell"\n[[algorithm]]\n'
            'name = "mlt"\nrenderer = "luxcore"\nsampler = "metropolis"\nlarge_step_rate = 0.05\nspp = 4\n')
    with pytest.raises(StudyError, match=r"algorithm\[0\]: threads = 2 .*cooldown_check = false"):
        parse_study(text)
    parse_study(text.replace("threads = 2", "threads = 1"))
    parse_study(text + "cooldown_check = false\n")
