"""The Mitsuba 3 backend, with real renders at 32x32 to 64x64."""

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from lterror.errors import RenderError, StudyError
from lterror.render import get_backend
from lterror.render.mitsuba import MitsubaBackend, find_llvm, llvm_library_version, write_mitsuba_xml
from lterror.scenes import builtin_scene

LUM = np.array([0.212671, 0.715160, 0.072169])
LLVM15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"


def backend(scene="cornell", res=32, threads=2, **algo):
    b = MitsubaBackend()
    sc = builtin_scene(scene) if isinstance(scene, str) else scene
    b.prepare(sc, {"name": "t", "renderer": "mitsuba", **algo}, resolution=(res, res), threads=threads)
    return b


def test_registry_and_version():
    assert get_backend("mitsuba") is MitsubaBackend and MitsubaBackend.name == "mitsuba"
    assert re.fullmatch(r"mitsuba 3\.\d+\.\d+ \((llvm_ad_rgb|scalar_rgb)\)", MitsubaBackend.version())


@pytest.mark.parametrize("algo,match", [
    ({"integrator": "bdpt"}, r"integrator = 'bdpt'.*allowed values: path, volpath, ptracer"),
    ({"sampler": "sobol"}, r"sampler = 'sobol'.*independent, stratified, multijitter, orthogonal, ldsampler"),
    ({"pixel_filter": "lanczos"}, r"pixel_filter = 'lanczos'.*box, tent, gaussian"),
    ({"variant": "cuda_ad_rgb"}, r"variant = 'cuda_ad_rgb'.*auto, llvm_ad_rgb, scalar_rgb"),
    ({"max_depth": 0}, r"max_depth = 0.*integer >= 1 or -1"),
    ({"max_depth": 2.5}, r"max_depth"),
    ({"rr_depth": 0}, r"rr_depth = 0"),
    ({"spp": 0}, r"spp = 0.*integer >= 1"),
])
def test_validate_names_key_and_allowed_values(algo, match):
    with pytest.raises(StudyError, match=match):
        MitsubaBackend.validate(algo)


def _documented(key: str) -> list[str]:
    """The values docs/scenes.md lists for an algorithm key (its options table's second column)."""
    text = (Path(__file__).resolve().parents[2] / "docs" / "scenes.md").read_text()
    row = re.search(rf"^\| `{key}` \| ([^|]+) \|", text, re.M)
    assert row, f"docs/scenes.md documents no {key}"
    return [v.strip() for v in row.group(1).split(",")]


def test_validate_accepts_every_documented_choice():
    """Every integrator and sampler the documentation lists is accepted, and renders: a finite,
    non-black image at 8x8 with at least the budget asked for."""
    integrators, samplers = _documented("integrator"), _documented("sampler")
    assert len(integrators) >= 3 and len(samplers) >= 5
    for i in integrators:
        for s in samplers:
            algo = {"integrator": i, "sampler": s, "max_depth": -1, "spp": 3}
            MitsubaBackend.validate(algo)
            r = backend(res=8, threads=1, **algo).render(seed=1, spp=3)
            assert r.image.shape == (8, 8, 3) and np.all(np.isfinite(r.image)) and r.image.sum() > 0, (i, s)
            assert r.spp >= 3 and r.extra["integrator"] == i and r.extra["sampler"] == s


def test_same_seed_bit_identical_and_result_fields():
    b = backend(res=48)
    b.warmup()
    r1, r2 = b.render(seed=12345, spp=4), b.render(seed=12345, spp=4)
    assert r1.image.dtype == np.float32 and r1.image.shape == (48, 48, 3)
    assert np.array_equal(r1.image, r2.image)
    assert r1.spp == 4 and r1.threads == 2 and r1.seconds > 0 and r1.cpu_seconds > 0
    assert r1.extra["variant"] in ("llvm_ad_rgb", "scalar_rgb") and r1.extra["pixel_filter"] == "box"
    # a second backend object (as in a resumed study) gives the same image too
    assert np.array_equal(backend(res=48).render(seed=12345, spp=4).image, r1.image)
    assert not np.array_equal(b.render(seed=12346, spp=4).image, r1.image)


def test_different_seeds_give_independent_errors():
    # Residual of run a against run b, and of run c against run d (four consecutive seeds): with
    # independent seeds the two residual images are uncorrelated. Rank (Spearman) correlation,
    # because the per-pixel errors are heavy-tailed (light edges, fireflies) and a few outliers
    # would dominate a Pearson correlation. Under independence it is about N(0, 1/n), n = 4096
    # pixels, sd 0.0156 (measured over 9 seed quadruples: sd 0.022, ties at the always-white light
    # pixels shrink n). Threshold 0.1 = 4.5 measured sd: false-failure probability below 1e-5.
    # Repeated or shifted seed streams give correlations near 1.
    from scipy.stats import spearmanr

    b = backend(res=64)
    y = [b.render(seed=s, spp=4).image @ LUM for s in (101, 102, 103, 104)]
    r1, r2 = y[0] - y[1], y[2] - y[3]
    assert r1.std() > 0 and r2.std() > 0
    rho = spearmanr(r1.ravel(), r2.ravel())[0]
    assert abs(rho) < 0.1, rho
    # nor are consecutive seeds' streams shifted by a pixel
    rho_shift = spearmanr((y[0] - y[2])[:, 1:].ravel(), (y[1] - y[3])[:, :-1].ravel())[0]
    assert abs(rho_shift) < 0.1, rho_shift
    # a seed reused is caught: the same run twice correlates fully
    assert spearmanr(r1.ravel(), (b.render(seed=101, spp=4).image @ LUM - y[1]).ravel())[0] > 0.99


def test_threads_and_bad_seeds():
    import drjit as dr

    b = backend(threads=1)
    assert dr.thread_count() == 1 and b.render(seed=0, spp=1).threads == 1
    for seed in (-1, 2**32, 1.5):
        with pytest.raises(RenderError, match="seed"):
            b.render(seed=seed, spp=1)
    with pytest.raises(RenderError, match="spp"):
        b.render(seed=1, spp=0)
    backend(threads=2)  # leave the pool as the other tests expect it


def test_integrators_agree_and_samplers_report_real_spp():
    # All three integrators estimate the same image: compare image means at 64 spp (each mean
    # averages 65536 samples; the measured spread between them is about 1 %, tolerance 5 %).
    ref = backend(integrator="path").render(seed=7, spp=64).image.mean()
    for integ in ("volpath", "ptracer"):
        m = backend(integrator=integ).render(seed=7, spp=64).image.mean()
        assert abs(m / ref - 1) < 0.05, (integ, m, ref)
    # budgets are rounded up by the structured samplers; the result says what was rendered
    for sampler, real in [("stratified", 9), ("multijitter", 6), ("orthogonal", 9), ("independent", 5)]:
        r = backend(sampler=sampler, res=16).render(seed=3, spp=5)
        assert r.spp == real and np.isfinite(r.image).all(), sampler
    r = backend(sampler="ldsampler", res=16).render(seed=3, spp=5)
    assert r.spp >= 5 and np.isfinite(r.image).all()


def test_xml_export_matches_dict_render(tmp_path):
    import mitsuba as mi

    scene = builtin_scene("caustic")
    xml = write_mitsuba_xml(scene, tmp_path / "caustic.xml", spp=8, resolution=(32, 32))
    assert xml.is_file() and sorted(p.name for p in (tmp_path / "caustic_meshes").iterdir()) == [
        "000_floor.ply", "001_back.ply", "002_sphere.ply", "003_light.ply"]
    assert not list(tmp_path.rglob(".*.partial"))
    ref = backend(scene, res=32)
    direct = ref.render(seed=5, spp=8).image
    loaded = mi.load_file(str(xml), spp=8, seed=5)
    from_xml = np.array(mi.render(loaded), dtype=np.float32)
    # the same geometry (float32 positions, normals, flat faces), materials and camera
    np.testing.assert_allclose(from_xml.mean(), direct.mean(), rtol=1e-4)
    assert np.mean(np.abs(from_xml - direct)) < 1e-4 * direct.mean() + 1e-7
    # the backend loads the XML file with the study's own settings overriding the file's
    via_path = backend(xml, res=32).render(seed=5, spp=8).image
    np.testing.assert_array_equal(via_path, from_xml)
    wide = backend(xml, res=40, sampler="stratified", integrator="ptracer").render(seed=5, spp=8)
    assert wide.image.shape == (40, 40, 3) and wide.spp == 9


# a scene file with its own 24x16 film and a Gaussian filter the backend must replace by the box
OWN_SIZE_XML = """<scene version="3.0.0">
  <default name="w" value="24"/>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="$w"/><integer name="height" value="16"/>
      <rfilter type="gaussian"/></film>
  </sensor>
  <shape type="sphere"><bsdf type="diffuse"/></shape>
  <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
</scene>
"""


def test_xml_file_without_resolution_keeps_its_film_size(tmp_path):
    xml = tmp_path / "own.xml"
    xml.write_text(OWN_SIZE_XML)
    b = MitsubaBackend()
    b.prepare(xml, {"name": "t", "renderer": "mitsuba", "max_depth": 3}, resolution=None, threads=2)
    r = b.render(seed=3, spp=2)
    assert r.image.shape == (16, 24, 3) and r.extra["width"] == 24 and r.extra["height"] == 16
    assert r.extra["pixel_filter"] == "box" and 0.05 < r.image.mean() < 1.5  # sphere under a white sky
    # a study resolution still overrides the file's size
    big = MitsubaBackend()
    big.prepare(xml, {"name": "t", "renderer": "mitsuba"}, resolution=(20, 12), threads=2)
    r2 = big.render(seed=3, spp=2)
    assert r2.image.shape == (12, 20, 3) and (r2.extra["width"], r2.extra["height"]) == (20, 12)
    # built-in scenes record their own size too
    assert backend(res=16).render(seed=1, spp=1).extra["width"] == 16


def test_bad_scene_files_raise_render_error(tmp_path):
    with pytest.raises(RenderError, match="no such Mitsuba scene file"):
        backend(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='ply'>")
    with pytest.raises(RenderError, match="bad.xml: cannot read"):
        backend(bad)
    nosensor = tmp_path / "nosensor.xml"
    nosensor.write_text("<scene version='3.0.0'><shape type='sphere'/></scene>")
    with pytest.raises(RenderError, match="no <sensor>"):
        backend(nosensor)
    with pytest.raises(RenderError, match="before prepare"):
        MitsubaBackend().render(seed=1, spp=1)


def test_llvm_version_from_file_names():
    assert llvm_library_version("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert llvm_library_version("/x/libLLVM.so.19.1") == 19
    assert llvm_library_version("/x/libLLVM-17.so") == 17
    assert llvm_library_version("/nonexistent/libLLVM.so") is None
    status = find_llvm()  # drjit is imported by now: reports the loaded library
    assert status.path is None or "LLVM" in status.path


_CHILD = textwrap.dedent("""
    from lterror.render.mitsuba import MitsubaBackend
    from lterror.scenes import builtin_scene
    b = MitsubaBackend()
    b.prepare(builtin_scene("cornell"), {}, resolution=(16, 16), threads=1)
    r = b.render(seed=1, spp=2)
    import sys
    sys.stderr.write("VARIANT " + r.extra["variant"] + " MEAN %.3f\\n" % r.image.mean())
""")


def _child(env_extra):
    env = {k: v for k, v in os.environ.items() if k != "DRJIT_LIBLLVM_PATH"}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, env=env,
                          timeout=120)


@pytest.mark.skipif(not Path(LLVM15).exists(), reason="needs Debian 12's libLLVM-15 to reproduce the abort")
def test_old_llvm_falls_back_to_scalar_with_one_notice():
    # with LLVM 15, llvm_ad_rgb would abort the process at the first render
    p = _child({"DRJIT_LIBLLVM_PATH": LLVM15})
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == ""
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    notices = [ln for ln in lines if ln.startswith("lterror: mitsuba uses scalar_rgb")]
    assert len(notices) == 1 and "LLVM 15" in notices[0] and "libllvm19" in notices[0]
    assert any(ln.startswith("VARIANT scalar_rgb") for ln in lines)


def test_default_process_uses_llvm_and_keeps_stdout_clean():
    if not find_llvm().usable:
        pytest.skip("no libLLVM >= 17 on this machine")
    p = _child({})
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout == "" and "VARIANT llvm_ad_rgb" in p.stderr and "lterror: mitsuba" not in p.stderr


def test_a_scene_files_folder_does_not_outlive_its_load(tmp_path):
    """Mitsuba's file resolver is process-global: a scene file's folder resolves its own meshes
    while it loads and is gone afterwards, so a later job's relative paths cannot find them (a
    long-lived worker serves many studies)."""
    import mitsuba as mi

    first = write_mitsuba_xml(builtin_scene("caustic"), tmp_path / "a" / "caustic.xml", spp=2, resolution=(8, 8))
    b = MitsubaBackend()
    b.prepare(first, {"name": "t", "renderer": "mitsuba"}, resolution=(8, 8), threads=1)  # selects the variant
    resolver = mi.file_resolver()
    before = [str(resolver[i]) for i in range(len(resolver))]
    b.prepare(first, {"name": "t", "renderer": "mitsuba"}, resolution=(8, 8), threads=1)
    assert b.render(seed=1, spp=2).image.sum() > 0  # its meshes were found
    assert [str(resolver[i]) for i in range(len(resolver))] == before
    # another folder's scene naming the same relative mesh paths does not find the first's
    other = tmp_path / "b" / "caustic.xml"
    other.parent.mkdir()
    other.write_text(first.read_text())
    with pytest.raises(RenderError):
        MitsubaBackend().prepare(other, {"name": "t", "renderer": "mitsuba"}, resolution=(8, 8), threads=1)
