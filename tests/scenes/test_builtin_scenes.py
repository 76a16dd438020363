"""Built-in scenes: registry, parameters, structure, and tiny real renders (Mitsuba 3)."""

import numpy as np
import pytest

from lterror.errors import StudyError
from lterror.scenes import BUILTIN_SCENES, Scene, builtin_scene
from lterror.scenes import geometry as g

NAMES = ["cornell", "caustic", "torus", "ajar", "box", "bottle", "bathroom"]


def test_registry_lists_the_seven_scenes():
    assert list(BUILTIN_SCENES) == NAMES
    for entry in BUILTIN_SCENES.values():
        assert entry.description
        for p in entry.parameters.values():
            assert p.description and p.allowed()


@pytest.mark.parametrize("name", NAMES)
def test_scene_is_well_formed(name):
    s = builtin_scene(name)
    assert isinstance(s, Scene) and s.name == name
    assert s.resolution == (128, 128) and s.max_depth >= 8
    assert set(s.parameters) == set(BUILTIN_SCENES[name].parameters)
    assert s.emitters(), "every scene has a light"
    for m in s.meshes:
        assert m.material in s.materials
        assert m.vertices.ndim == 2 and m.vertices.shape[1] == 3 and np.isfinite(m.vertices).all()
        assert m.faces.dtype == np.int32 and m.faces.min() >= 0 and m.faces.max() < len(m.vertices)
        p = m.vertices[m.faces]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        assert area.min() > 1e-8, f"{name}/{m.name}: degenerate triangle"
        if m.normals is not None:
            assert m.normals.shape == m.vertices.shape
            np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-9)
    for e in s.emitters():
        assert all(c > 0 for c in e.emission)
        assert s.materials[e.material].reflectance == (0.0, 0.0, 0.0)


def test_lights_face_into_the_scene():
    # every light's front (normal side) looks at the camera's side of the room or at its target
    for name in NAMES:
        s = builtin_scene(name)
        for e in s.emitters():
            n = g.face_normals(e.vertices, e.faces).mean(axis=0)
            centre = e.vertices.mean(axis=0)
            target = np.asarray(s.camera.target)
            if name == "ajar":
                assert n[0] < -0.99, "ajar's light faces away from the gap (towards -x)"
                assert centre[0] < 0, "ajar's light is in the far room"
            elif name == "bathroom":
                assert n[1] > 0.999, "bathroom's light strip faces the ceiling (the room is lit indirectly)"
            else:
                assert np.dot(n, target - centre) > 0, f"{name}: light faces away from the scene"


@pytest.mark.parametrize("size,radiance", [(0.25, 1280.0), (1.0, 80.0), (4.0, 5.0)])
def test_box_light_has_equal_power(size, radiance):
    s = builtin_scene("box", light_size=size, glass_roughness=1 / 2048)
    (light,) = s.emitters()
    assert light.emission == (radiance, radiance, radiance)
    p = light.vertices[light.faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    assert np.isclose(area, size**2)
    assert s.materials["glass"].kind == "rough_dielectric" and s.materials["glass"].alpha == 1 / 2048
    assert s.parameters == {"glass_roughness": 1 / 2048, "light_size": size}


def test_torus_material_choice():
    assert builtin_scene("torus").materials["body"].kind == "dielectric"
    assert builtin_scene("torus", material="glossy").materials["body"].kind == "rough_conductor"


def test_bottle_interfaces_have_the_media_on_their_two_sides():
    s = builtin_scene("bottle")
    assert s.parameters == {"liquid": True, "light_size": 0.2} and s.max_depth == 16
    by_name = {m.name: m for m in s.meshes}
    mat = {n: s.materials[m.material] for n, m in by_name.items()}
    assert all(m.kind == "dielectric" for k, m in mat.items() if k.startswith(("bottle", "liquid")))
    # air | glass, liquid | glass (ratio 1.5 / 1.33 across the wet wall), air | liquid
    assert (mat["bottle"].ior, mat["bottle"].exterior_ior) == (1.5, 1.0)
    assert (mat["bottle_inside"].ior, mat["bottle_inside"].exterior_ior) == (1.5, 1.0)
    assert (mat["bottle_wet"].ior, mat["bottle_wet"].exterior_ior) == (1.5, 1.33)
    assert (mat["liquid"].ior, mat["liquid"].exterior_ior) == (1.33, 1.0)
    # the front (exterior_ior's side) of the wet wall faces the axis, where the liquid is; the
    # liquid's surface faces up into the air; the bottle stands on the table
    wet = by_name["bottle_wet"]
    fn = g.face_normals(wet.vertices, wet.faces)
    axis = np.array([0.1, 0.0, -0.1])
    radial = wet.vertices[wet.faces].mean(axis=1) - axis
    side = np.abs(fn[:, 1]) < 0.5
    assert np.all(np.sum((fn * radial)[side][:, [0, 2]], axis=1) < 0)
    top = by_name["liquid"]
    assert np.all(g.face_normals(top.vertices, top.faces)[:, 1] > 0.999)
    table_top = by_name["table"].vertices[:, 1].max()
    assert 0 < by_name["bottle"].vertices[:, 1].min() - table_top < 1e-3
    dry = builtin_scene("bottle", liquid=False)
    assert {"bottle_wet", "liquid"}.isdisjoint(m.name for m in dry.meshes)
    assert dry.parameters["liquid"] is False


@pytest.mark.parametrize("size", [0.05, 0.2, 1.0])
def test_bottle_light_has_equal_power(size):
    (light,) = builtin_scene("bottle", light_size=size).emitters()
    p = light.vertices[light.faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    assert np.isclose(area, size**2) and np.isclose(light.emission[0] * area, 10.0)


def test_bathroom_tiles_mirror_and_hidden_light():
    s = builtin_scene("bathroom", tile_roughness=0.1)
    assert s.parameters == {"tile_roughness": 0.1, "mirror": True}
    m = s.materials
    assert m["floor_dark"].kind == m["wall_tile"].kind == "glossy"
    assert m["floor_dark"].alpha == m["floor_light"].alpha == 0.1 and np.isclose(m["wall_tile"].alpha, 0.4)
    assert builtin_scene("bathroom", tile_roughness=0.5).materials["wall_tile"].alpha == 1.0
    assert m["mirror"].kind == "conductor" and "mirror" in [x.name for x in s.meshes]
    assert "mirror" not in [x.name for x in builtin_scene("bathroom", mirror=False).meshes]
    # the light strip faces the ceiling, is hidden from the camera (max_depth 1 renders black) and
    # the room is lit through the ceiling and walls
    (light,) = s.emitters()
    assert np.all(g.face_normals(light.vertices, light.faces)[:, 1] > 0.999)
    assert _render(s, max_depth=1, spp=4).max() == 0.0


@pytest.mark.parametrize("call,match", [
    (lambda: builtin_scene("teapot"), (r"'teapot'.*allowed values: cornell, caustic, torus, ajar, box, bottle, "
                                       r"bathroom")),
    (lambda: builtin_scene("cornell", size=2), r"unknown parameter\(s\) size.*none"),
    (lambda: builtin_scene("box", roughness=0.1), r"roughness.*allowed parameters: glass_roughness, light_size"),
    (lambda: builtin_scene("box", light_size=0), r"light_size = 0 is out of range.*\(0, 7\]"),
    (lambda: builtin_scene("box", light_size=float("nan")), r"light_size"),
    (lambda: builtin_scene("box", glass_roughness="1/256"), r"glass_roughness = '1/256' must be a number"),
    (lambda: builtin_scene("box", glass_roughness=True), r"must be a number"),
    (lambda: builtin_scene("torus", material="wood"), r"material = 'wood'.*'glass', 'glossy'"),
    (lambda: builtin_scene("ajar", opening_deg=120), r"opening_deg.*\(0, 90\]"),
    (lambda: builtin_scene("bottle", liquid="yes"), (r"scene 'bottle': liquid = 'yes' is not allowed; allowed "
                                                     r"values: true or false")),
    (lambda: builtin_scene("bottle", liquid=1), r"liquid = 1 is not allowed.*true or false"),
    (lambda: builtin_scene("bottle", light_size=1.5), r"light_size = 1.5 is out of range.*\(0, 1\]"),
    (lambda: builtin_scene("bottle", ior=1.4), (r"unknown parameter\(s\) ior.*allowed parameters: light_size, "
                                                r"liquid")),
    (lambda: builtin_scene("bathroom", tile_roughness=0), r"tile_roughness = 0 is out of range.*\(0, 1\]"),
    (lambda: builtin_scene("bathroom", tile_roughness="rough"), r"tile_roughness = 'rough' must be a number"),
    (lambda: builtin_scene("bathroom", mirror="false"), r"mirror = 'false' is not allowed.*true or false"),
])
def test_bad_names_and_parameters_raise_study_error(call, match):
    with pytest.raises(StudyError, match=match):
        call()


# ----------------------------------------------------------------------------------------------
# real renders (tiny)


def _render(scene, *, spp=4, res=32, seed=1, **algo):
    from lterror.render.mitsuba import MitsubaBackend

    b = MitsubaBackend()
    b.prepare(scene, {"integrator": "path", **algo}, resolution=(res, res), threads=2)
    return b.render(seed=seed, spp=spp).image


@pytest.mark.parametrize("name", NAMES)
def test_every_scene_renders_lit(name):
    img = _render(builtin_scene(name), spp=16 if name in ("ajar", "bathroom") else 4)
    assert img.shape == (32, 32, 3) and np.isfinite(img).all() and img.min() >= 0
    lum = img @ np.array([0.212671, 0.715160, 0.072169])
    # not black: most pixels receive light; in ajar the camera room is lit only through the gap,
    # which path tracing finds rarely (0.22 of the pixels at 16 spp with this seed); the bathroom
    # is lit through its ceiling (0.73 of the pixels at 4 spp, 0.99 at 16)
    assert np.mean(lum > 0) > (0.1 if name == "ajar" else 0.8), name


def test_ajar_light_is_hidden_and_the_closed_door_seals():
    # max_depth 1 shows emitters seen directly: none, the light faces away from the camera
    assert _render(builtin_scene("ajar"), max_depth=1, spp=8).max() == 0.0
    # the door closed: no light reaches the camera room at all, so no crack leaks light
    closed = BUILTIN_SCENES["ajar"].builder(opening_deg=0.0)
    assert _render(closed, spp=32).max() == 0.0
    # and the default gap lets light through to the camera room
    assert _render(builtin_scene("ajar"), spp=8).mean() > 0.01


def test_emitter_is_one_sided_on_the_ccw_side():
    from lterror.scenes.model import Camera, Material

    def scene(light_normal):
        floor = g.mesh("floor", g.rect((0, 0, 0), (4, 4), "+y"), "white")
        light = g.mesh("light", g.rect((0, 1, 0), (0.5, 0.5), light_normal), "black", emission=(5, 5, 5))
        return Scene("t", Camera((0, 0.5, 3), (0, 0, 0)), {"white": Material("diffuse"),
                     "black": Material("diffuse", (0, 0, 0))}, (floor, light), max_depth=3)

    down, up = _render(scene("-y"), spp=4), _render(scene("+y"), spp=4)
    assert down.mean() > 0.01 and up.max() == 0.0
