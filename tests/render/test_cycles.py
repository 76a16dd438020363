"""Cycles backend: real bpy renders at tiny sizes, compared with real Mitsuba renders.

bpy 4.5 needs numpy < 2, so `make test` runs this file a second time in .venv-cycles
(scripts/setup-cycles.sh); in the main environment the tests that render skip, saying so.
Statistical tests use fixed seeds; each states its false-failure probability.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from lterror.errors import RenderError, StudyError
from lterror.render.base import OptionError
from lterror.render.cycles import CyclesBackend, bounces, sample_window, settings

BUDGET_SECONDS = 90  # the agreement test renders 4 ensembles with each renderer


def _bpy_problem() -> str | None:
    from lterror.render.cycles.loader import check_installed

    try:
        check_installed()
    except RenderError as exc:
        return str(exc)
    return None


needs_bpy = pytest.mark.skipif(_bpy_problem() is not None,
                               reason=f"{_bpy_problem()}; `make test` runs this file in .venv-cycles too")


# ------------------------------------------------------------------------------------------
# options (no renderer)


@pytest.mark.parametrize("table, key", [
    ({"sampler": "independent"}, "sampler"),
    ({"max_depth": 1}, "max_depth"),
    ({"denoise": "optix"}, "denoise"),
    ({"guiding_training_samples": 64}, "guiding_training_samples"),  # without guiding = true
    ({"blur_glossy": -1}, "blur_glossy"),
    ({"light_tree": "no"}, "light_tree"),
])
def test_validation_names_the_key(table, key):
    with pytest.raises(OptionError) as exc:
        CyclesBackend.validate(table)
    assert exc.value.key == key and str(exc.value).startswith(key)


def test_settings_facts_depth_and_sample_window():
    s = settings({"guiding": True})
    assert s["sampler"] == "blue_noise" and s["guiding_training_samples"] == 128 and s["blur_glossy"] == 0
    assert "guiding_training_samples" not in settings({})
    assert CyclesBackend.facts({}) == {"integrator": "path", "sampler": "blue_noise", "sampler_kind": "qmc",
                                       "consistent_biased": False}
    assert CyclesBackend.facts({"denoise": "oidn", "sampler": "sobol"}) == {
        "integrator": "path+oidn", "sampler": "sobol", "sampler_kind": "qmc", "consistent_biased": True}
    assert (bounces(2), bounces(3), bounces(8), bounces(-1)) == (0, 1, 6, 1024)
    # sample 0 ignores the seed: a run renders samples 1..spp of spp + 1
    assert sample_window(16) == {"samples": 17, "use_sample_subset": True, "sample_offset": 1,
                                 "sample_subset_length": 16}
    assert CyclesBackend.preferred_threads == 2


# ------------------------------------------------------------------------------------------
# rendering


@pytest.fixture(scope="module")
def bpy():
    import bpy

    return bpy


def _cycles(scene, algorithm, res=(24, 24), threads=2):
    b = CyclesBackend()
    b.prepare(scene, algorithm, resolution=res, threads=threads)
    b.warmup()
    return b


@needs_bpy
def test_seeds_reproduce_and_sample_zero_is_skipped(bpy):
    """Same seed: bit-identical (also with guiding); other seeds differ. Cycles' own sample 0 puts
    every seed's first sample at the pixel centre: at 1 spp its pixels on the light's edge are the
    same for every seed (spread 0, a biased, seed-correlated estimate); the backend's runs skip it,
    so those pixels vary with the seed. Deterministic (fixed seeds), no false failures."""
    from pathlib import Path

    from lterror.render.cycles.loader import silenced_stdout
    from lterror.render.cycles.readout import read_render
    from lterror.scenes import builtin_scene

    for alg in ({"max_depth": 2}, {"max_depth": 3, "guiding": True}):
        b = _cycles(builtin_scene("cornell"), alg, res=(16, 16))
        a1, a2, c = (b.render(seed=s, spp=4).image for s in (7, 7, 8))
        assert np.array_equal(a1, a2) and not np.array_equal(a1, c), alg
        b.close()

    b = _cycles(builtin_scene("cornell"), {"max_depth": 2})
    ours = np.array([b.render(seed=s, spp=1).image.mean(axis=2) for s in range(8)])
    fine = b.render(seed=99, spp=64).image.mean(axis=2)
    sc = bpy.context.scene

    def cycles_own(seed):
        sc.cycles.seed, sc.cycles.use_sample_subset, sc.cycles.samples = seed, False, 1
        sc.update_tag()
        with silenced_stdout():
            bpy.ops.render.render(write_still=True)
        return read_render(Path(sc.render.filepath)).mean(axis=2)

    own = np.array([cycles_own(s) for s in range(8)])
    b.close()
    light = np.mean((18.4, 14.0, 6.75))  # depth 2: the ceiling around the light is black
    edge = (fine > 0.1 * light) & (fine < 0.9 * light)
    assert edge.sum() >= 6
    assert np.all(np.ptp(own, axis=0)[edge] == 0)
    assert np.all(np.ptp(ours, axis=0)[edge] > 0.1 * light)


@needs_bpy
def test_renders_print_nothing_and_record_what_they_are(tmp_path):
    """Blender's ~50 lines per render go nowhere (fd 1 silenced); the run records its settings,
    facts and Blender's version; OIDN smooths (its runs' pixel spread is far below the raw one's)."""
    code = ("from lterror.scenes import builtin_scene\nfrom lterror.render.cycles import CyclesBackend\n"
            "b = CyclesBackend(); b.prepare(builtin_scene('cornell'), {}, resolution=(8, 8), threads=1)\n"
            "b.warmup(); b.render(seed=1, spp=2); b.close()\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout == ""

    from lterror.scenes import builtin_scene

    raw = _cycles(builtin_scene("cornell"), {"max_depth": 3}, res=(32, 32))
    den = _cycles(builtin_scene("cornell"), {"max_depth": 3, "denoise": "oidn"}, res=(32, 32))
    r = raw.render(seed=3, spp=4)
    d = den.render(seed=3, spp=4)
    assert r.image.shape == (32, 32, 3) and r.image.dtype == np.float32 and r.threads == 2 and r.spp == 4
    assert r.extra["bounces"] == 1 and r.extra["sampler_kind"] == "qmc" and r.extra["width"] == 32
    assert d.extra["consistent_biased"] is True and d.extra["denoise"] == "oidn"
    # neighbouring-pixel differences on the floor (bottom quarter): noise, removed by the denoiser
    rough = [np.abs(np.diff(x.image[24:, 4:28].mean(axis=2), axis=1)).mean() for x in (r, d)]
    assert rough[1] < 0.5 * rough[0], rough
    assert CyclesBackend.version().startswith("cycles (blender 4.5")
    raw.close(), den.close()


@needs_bpy
def test_a_blend_file_renders_as_the_scene_it_holds(bpy, tmp_path):
    """A .blend scene (`[[scene]] file = "x.blend"`): the built-in cornell saved from Blender and
    opened again renders the same image for the same seed; bad files are named."""
    from lterror.scenes import builtin_scene

    b = _cycles(builtin_scene("cornell"), {"max_depth": 4}, res=(16, 16))
    want = b.render(seed=5, spp=4).image
    path = tmp_path / "cornell.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    b.close()
    f = _cycles(path, {"max_depth": 4}, res=None)
    got = f.render(seed=5, spp=4)
    assert got.extra["width"] == 16 and np.array_equal(got.image, want)
    f.close()
    (tmp_path / "bad.blend").write_bytes(b"not a blend file")
    with pytest.raises(RenderError, match="bad.blend: Blender cannot open it"):
        CyclesBackend().prepare(tmp_path / "bad.blend", {}, resolution=None, threads=1)
    with pytest.raises(RenderError, match=r"x\.xml: the cycles renderer reads \.blend files"):
        CyclesBackend().prepare(tmp_path / "x.xml", {}, resolution=None, threads=1)


@needs_bpy
def test_a_study_gives_cycles_two_threads_and_mitsuba_one(tmp_path):
    """threads per algorithm: the renderer's preference unless the table or the study says; the
    runs record it, with Blender's version and the facts."""
    from lterror.manifest import Manifest
    from lterror.runner import generate
    from lterror.study import parse_study

    text = ('name = "t"\nseed = 1\nruns = 2\nresolution = [16, 16]\n[[scene]]\nname = "cornell"\n'
            '[[algorithm]]\nname = "cy"\nrenderer = "cycles"\nspp = 2\nmax_depth = 3\n'
            '[[algorithm]]\nname = "mi"\nrenderer = "mitsuba"\nspp = 2\nmax_depth = 3\n')
    study = parse_study(text)
    assert [a.threads for a in study.algorithms] == [2, 1]
    assert [a.threads for a in parse_study(text.replace("runs = 2\n", "runs = 2\nthreads = 1\n")).algorithms] == [1, 1]
    with pytest.raises(StudyError, match=r"algorithm\[0\]\.max_depth = 1 is not allowed for the cycles renderer"):
        parse_study(text.replace("max_depth = 3", "max_depth = 1", 1))
    summary = generate(study, out=tmp_path / "s", progress=False)
    assert summary.ok, summary.failed[0]["error"]
    with Manifest(tmp_path / "s") as man:
        rows = {a: man.runs(algorithm=a) for a in ("cy", "mi")}
    assert {r["threads"] for r in rows["cy"]} == {2} and {r["threads"] for r in rows["mi"]} == {1}
    assert all(r["renderer_version"].startswith("cycles (blender 4.5") for r in rows["cy"])
    assert all(r["extra"]["sampler_kind"] == "qmc" for r in rows["cy"])


# ------------------------------------------------------------------------------------------
# agreement with Mitsuba 3


def _block_stats(images, k=2):
    """Per-run luminance of the whole image and of k x k blocks -> (mean, standard error)."""
    y = np.array([im.mean(axis=2) for im in images], dtype=np.float64)
    n, h, w = y.shape
    b = y[:, : h // k * k, : w // k * k].reshape(n, k, h // k, k, w // k).mean(axis=(2, 4)).reshape(n, -1)
    v = np.concatenate([y.mean(axis=(1, 2))[:, None], b], axis=1)
    return v.mean(axis=0), v.std(axis=0, ddof=1) / np.sqrt(n)


@needs_bpy
@pytest.mark.slow
@pytest.mark.parametrize("scene_name, depth, runs, cycles_spp, power", [
    ("cornell", 2, 8, 128, 0.03),  # the depth mapping: bounces = max_depth - 2 ...
    ("cornell", 3, 8, 128, 0.03),  # ... (off by one, cornell's mean moves by 12-14 %)
    ("cornell", 8, 8, 128, 0.03),
    ("caustic", 10, 12, 128, 0.1),
])
def test_agrees_with_mitsuba_at_equal_depth(scene_name, depth, runs, cycles_spp, power):
    """Cycles PT (blue noise, the backend's settings) against Mitsuba ``path`` at the same
    ``max_depth``, 24 x 24: the image mean and 2 x 2 blocks within k = 4.5 standard errors measured
    from both renderers' runs. Welch's statistic with about 2 (runs - 1) degrees of freedom: a
    false failure is about 5e-4 per value at 8 runs (14 dof), 2e-4 at 12 (22 dof); 5 values x 4
    cases, about 6e-3 in all (the caustic's heavy-tailed light edge raises it a little). A wrong
    depth mapping fails: cornell's mean at depth 2 is 0.136 and at depth 3 0.156, where the
    tolerance is 1.4-1.8 % of the mean (asserted below ``power``). Measured: ratios 0.99-1.003,
    |z| <= 1.6 on cornell; caustic's light-edge block 1.02-1.12 at |z| <= 1.3 (docs/cycles.md).
    """
    from lterror.render.mitsuba import MitsubaBackend
    from lterror.scenes import builtin_scene

    scene = builtin_scene(scene_name)
    c = _cycles(scene, {"max_depth": depth})
    cm, cs = _block_stats([c.render(seed=s, spp=cycles_spp).image for s in range(runs)])
    c.close()
    m = MitsubaBackend()
    m.prepare(scene, {"integrator": "path", "max_depth": depth}, resolution=(24, 24), threads=2)
    mm, ms = _block_stats([m.render(seed=1000 + s, spp=512).image for s in range(runs)])
    tol = 4.5 * np.sqrt(cs**2 + ms**2)
    assert tol[0] < power * mm[0], ("noise too large for a meaningful test", tol[0] / mm[0])
    assert not (np.abs(cm - mm) > tol).any(), ((cm / mm).round(4), (tol / mm).round(4))
