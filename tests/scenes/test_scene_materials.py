"""The material kinds of the renderer-neutral model in each backend: every kind translated or
refused by name, nested dielectric interfaces (``exterior_ior``) and the ``glossy`` blend, with
tiny real renders (Mitsuba 3 and LuxCore)."""

import numpy as np
import pytest

from lterror.errors import RenderError
from lterror.render.luxcore import LuxCoreBackend
from lterror.render.luxcore.scene import material_props
from lterror.render.mitsuba import MitsubaBackend
from lterror.render.mitsuba.translate import bsdf_spec
from lterror.scenes import builtin_scene
from lterror.scenes import geometry as g
from lterror.scenes.model import MATERIAL_KINDS, Camera, Material, Scene

BUDGET_SECONDS = 20


def _render(backend, scene, *, spp, seed=1, res=16, **algo):
    b = backend()
    b.prepare(scene, {"integrator": "path", **algo}, resolution=(res, res), threads=1)
    return b.render(seed=seed, spp=spp).image


def test_every_kind_translates_and_an_unknown_one_is_refused_by_name():
    # the backend imports Mitsuba (after pinning a usable libLLVM) and selects the variant
    MitsubaBackend().prepare(builtin_scene("cornell"), {"integrator": "path"}, resolution=(4, 4), threads=1)
    import mitsuba as mi

    for kind in MATERIAL_KINDS:
        m = Material(kind, alpha=0.2, specular=0.3, exterior_ior=1.33)
        mi.load_dict(bsdf_spec(m))  # Mitsuba accepts it
        assert material_props(f"m_{kind}", m)[f"scene.materials.m_{kind}.type"]
    glossy = bsdf_spec(Material("glossy", (0.2, 0.3, 0.4), alpha=0.2, specular=0.3))
    assert glossy["type"] == "blendbsdf" and glossy["weight"] == 0.3
    assert glossy["bsdf_1"]["specular_reflectance"]["value"] == [1.0, 1.0, 1.0]
    lux = material_props("t", Material("glossy", specular=0.3, alpha=0.2))
    assert lux["scene.materials.t.type"] == "mix" and lux["scene.materials.t.amount"] == 0.3
    assert lux["scene.materials.t.material2"] == "t__lobe" and lux["scene.textures.t__fresnel.kr"] == "1 1 1"
    nested = Material("dielectric", ior=1.5, exterior_ior=1.33)
    assert (bsdf_spec(nested)["int_ior"], bsdf_spec(nested)["ext_ior"]) == (1.5, 1.33)
    assert material_props("n", nested)["scene.materials.n.exteriorior"] == 1.33
    velvet = Material("velvet")  # type: ignore[arg-type]
    with pytest.raises(RenderError, match=r"'velvet' has no Mitsuba translation.*glossy"):
        bsdf_spec(velvet)
    with pytest.raises(RenderError, match=r"'velvet' has no LuxCore translation.*glossy"):
        material_props("v", velvet)


def _ghost_scene(exterior_ior):
    """An emitter card seen through a sphere of IOR 1.33 whose outside has ``exterior_ior``."""
    mats = {"black": Material("diffuse", (0, 0, 0)),
            "ghost": Material("dielectric", ior=1.33, exterior_ior=exterior_ior)}
    card = g.mesh("card", g.rect((0, 0, -1), (4, 4), "+z"), "black", emission=(2.0, 3.0, 4.0))
    ball = g.mesh("ball", g.uv_sphere((0, 0, 0), 0.5, rings=16, segments=32), "ghost")
    return Scene("ghost", Camera((0, 0, 3), (0, 0, 0), fov=20), mats, (card, ball), max_depth=6)


def test_index_matched_interface_is_invisible_in_both_renderers():
    """A liquid (1.33) in a medium of 1.33: no reflection, no refraction, so the card is seen
    through the sphere unchanged. Mitsuba's dielectric is deterministic here (every pixel exact);
    LuxCore's sphere pixels scatter (measured per-pixel sd 0.05-0.13 % at 256 spp), their mean
    within 0.02 %; asserted 0.5 %, so noise never fails it (> 10 sd). Were ``exterior_ior``
    ignored (air outside), the sphere would reflect light away: 0.95-0.96 measured."""
    want = np.array([2.0, 3.0, 4.0])
    mit = _render(MitsubaBackend, _ghost_scene(1.33), spp=4)
    np.testing.assert_allclose(mit, np.broadcast_to(want, mit.shape), rtol=1e-6)
    for exterior, inside in ((1.33, True), (1.0, False)):
        lux = _render(LuxCoreBackend, _ghost_scene(exterior), spp=256)[4:12, 4:12]
        ratio = lux.mean(axis=(0, 1)) / want
        assert (np.abs(ratio - 1) < 0.005).all() == inside, (exterior, ratio)


def test_glossy_blend_weights_the_white_ggx_lobe_alike():
    """A black-based ``glossy`` floor (only the GGX lobe reflects, weight 0.7) under a light, direct
    lighting only (max_depth 2): LuxCore's mix and Mitsuba's blendbsdf agree on the image mean up to
    the lobes' known difference. Measured with 8 runs x 64 spp each at 16x16 in three ensembles:
    LuxCore / Mitsuba = 0.985, 0.979, 0.988 (standard error 0.3-0.35 %): LuxCore's GGX lobe
    (``metal2``, Schlick's shadowing term) is 1-2 % darker at alpha 0.3, as for the tinted
    ``rough_conductor`` (tests/render/test_luxcore.py). Asserted: within 3 % plus 4.5 measured
    standard errors, false failure below 1e-4 (Student-t, 14 dof). The weight read the wrong way
    round (the lobe at 0.3) would give 3/7 of the mean."""
    mats = {"floor": Material("glossy", (0.0, 0.0, 0.0), alpha=0.3, specular=0.7),
            "black": Material("diffuse", (0, 0, 0))}
    floor = g.mesh("floor", g.rect((0, 0, 0), (6, 6), "+y"), "floor")
    light = g.mesh("light", g.facing_quad((0, 1.0, -1.5), (0, -1.0, 1.5), (1.0, 1.0)), "black",
                   emission=(5.0, 5.0, 5.0))
    scene = Scene("glossy", Camera((0, 1.0, 2.0), (0, 0, -0.5), fov=50), mats, (floor, light), max_depth=2)
    means = {}
    for backend in (MitsubaBackend, LuxCoreBackend):
        b = backend()
        b.prepare(scene, {"integrator": "path"}, resolution=(16, 16), threads=1)
        means[backend] = np.array([b.render(seed=s, spp=64).image.mean() for s in range(8)])
    m, lx = means[MitsubaBackend], means[LuxCoreBackend]
    se = np.sqrt(m.var(ddof=1) / 8 + lx.var(ddof=1) / 8)
    assert m.mean() > 0.01
    assert abs(lx.mean() - m.mean()) < 4.5 * se + 0.03 * m.mean(), (lx.mean() / m.mean(), se / m.mean())


def test_bathroom_xml_export_matches_dict_render(tmp_path):
    """The nested ``blendbsdf`` of the glossy tiles survives the XML export."""
    import mitsuba as mi

    from lterror.render.mitsuba import write_mitsuba_xml

    scene = builtin_scene("bathroom")
    direct = _render(MitsubaBackend, scene, spp=4, seed=5)
    xml = write_mitsuba_xml(scene, tmp_path / "bathroom.xml", spp=4, resolution=(16, 16))
    assert 'type="blendbsdf"' in xml.read_text()
    from_xml = np.array(mi.render(mi.load_file(str(xml), spp=4, seed=5)), dtype=np.float32)
    np.testing.assert_allclose(from_xml.mean(), direct.mean(), rtol=1e-4)
