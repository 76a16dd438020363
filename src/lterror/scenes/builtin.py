"""The built-in procedural scenes: ``cornell``, ``caustic``, ``torus``, ``ajar`` and ``box``.

Each scene is built from triangle meshes, the material kinds of :mod:`lterror.scenes.model` and
one-sided area lights, so that every backend renders the same thing. Nothing is downloaded.

>>> from lterror.scenes import builtin_scene
>>> scene = builtin_scene("box", light_size=0.25, glass_roughness=1 / 2048)
>>> scene.parameters
{'glass_roughness': 0.00048828125, 'light_size': 0.25}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

from lterror.errors import StudyError
from lterror.scenes import geometry as g
from lterror.scenes.model import Camera, Material, Scene

WHITE = (0.725, 0.71, 0.68)
RED = (0.63, 0.065, 0.05)
GREEN = (0.14, 0.45, 0.091)
#: material of every emitter: black, so that the (unlit) back of a light reflects nothing
EMITTER_MATERIAL = Material("diffuse", reflectance=(0.0, 0.0, 0.0))

#: power of the ``box`` scene's light in radiance x area: 1280 x 0.25^2 = 80 x 1^2 = 5 x 4^2
BOX_LIGHT_POWER = 80.0


@dataclass(frozen=True)
class SceneParameter:
    """One parameter of a built-in scene.

    ``kind`` is ``float`` or ``str``; floats must lie in ``(low, high]``, strings in ``choices``.
    """

    default: Any
    description: str
    kind: type = float
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()

    def allowed(self) -> str:
        if self.kind is str:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        return f"a number in ({self.low:g}, {self.high:g}]"

    def check(self, scene: str, name: str, value: Any) -> Any:
        if self.kind is str:
            if value not in self.choices:
                raise StudyError(f"scene {scene!r}: {name} = {value!r} is not allowed; "
                                 f"allowed values: {self.allowed()}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise StudyError(f"scene {scene!r}: {name} = {value!r} must be a number "
                             f"({self.allowed()}), e.g. {name} = {self.default!r}")
        v = float(value)
        if not (math.isfinite(v) and self.low < v <= self.high):
            raise StudyError(f"scene {scene!r}: {name} = {value!r} is out of range; "
                             f"allowed values: {self.allowed()}")
        return v


@dataclass(frozen=True)
class BuiltinScene:
    """A named scene builder with documented parameters; call it to build the :class:`Scene`."""

    name: str
    description: str
    builder: Callable[..., Scene]
    parameters: dict[str, SceneParameter] = field(default_factory=dict)

    def __call__(self, **params: Any) -> Scene:
        unknown = sorted(set(params) - set(self.parameters))
        if unknown:
            allowed = ", ".join(sorted(self.parameters)) or "none (this scene has no parameters)"
            raise StudyError(f"scene {self.name!r}: unknown parameter(s) {', '.join(unknown)}; "
                             f"allowed parameters: {allowed}")
        values = {k: p.default for k, p in self.parameters.items()}
        values.update({k: self.parameters[k].check(self.name, k, v) for k, v in params.items()})
        return self.builder(**values)


# --------------------------------------------------------------------------------------------
# cornell


def _cornell() -> Scene:
    mats = {"white": Material("diffuse", WHITE), "red": Material("diffuse", RED),
            "green": Material("diffuse", GREEN), "emitter": EMITTER_MATERIAL}
    tall = g.transform(g.box((-0.29, 0.0, -0.29), (0.29, 1.2, 0.29)), rotate_y_deg=-18,
                       translate=(-0.34, 0.0, -0.3))
    short = g.transform(g.box((-0.3, 0.0, -0.3), (0.3, 0.6, 0.3)), rotate_y_deg=17,
                        translate=(0.35, 0.0, 0.35))
    meshes = (
        g.mesh("floor", g.rect((0, 0, 0), (2, 2), "+y"), "white"),
        g.mesh("ceiling", g.rect((0, 2, 0), (2, 2), "-y"), "white"),
        g.mesh("back", g.rect((0, 1, -1), (2, 2), "+z"), "white"),
        g.mesh("left", g.rect((-1, 1, 0), (2, 2), "+x"), "red"),
        g.mesh("right", g.rect((1, 1, 0), (2, 2), "-x"), "green"),
        g.mesh("tall_box", tall, "white"),
        g.mesh("short_box", short, "white"),
        # just below the ceiling, facing down: its unlit back faces the ceiling
        g.mesh("light", g.rect((0, 1.995, 0), (0.5, 0.4), "-y"), "emitter",
               emission=(18.4, 14.0, 6.75)),
    )
    return Scene(name="cornell", camera=Camera((0.0, 1.0, 3.9), (0.0, 1.0, 0.0), fov=37.5),
                 materials=mats, meshes=meshes, resolution=(128, 128), max_depth=8,
                 description="diffuse Cornell box (open front), small ceiling light")


# --------------------------------------------------------------------------------------------
# caustic


def _caustic() -> Scene:
    mats = {"floor": Material("diffuse", (0.6, 0.6, 0.6)), "wall": Material("diffuse", (0.5, 0.55, 0.6)),
            "glass": Material("dielectric", ior=1.5), "emitter": EMITTER_MATERIAL}
    centre = (0.0, 0.501, 0.0)
    light_pos = (-1.6, 2.2, 0.3)
    to_sphere = tuple(c - p for c, p in zip(centre, light_pos))
    meshes = (
        g.mesh("floor", g.rect((0, 0, -0.5), (8, 7), "+y"), "floor"),
        g.mesh("back", g.rect((0, 2, -4), (8, 4), "+z"), "wall"),
        g.mesh("sphere", g.uv_sphere(centre, 0.5, rings=32, segments=64), "glass"),
        # small, aimed at the sphere from above left: the caustic lands on the floor to the right
        g.mesh("light", g.facing_quad(light_pos, to_sphere, (0.25, 0.25)), "emitter",
               emission=(400.0, 400.0, 400.0)),
    )
    return Scene(name="caustic", camera=Camera((0.4, 1.6, 3.3), (0.25, 0.3, 0.0), fov=32.0),
                 materials=mats, meshes=meshes, resolution=(128, 128), max_depth=10,
                 description="glass sphere on a diffuse floor lit by a small area light: a caustic")


# --------------------------------------------------------------------------------------------
# torus


def _torus(material: str) -> Scene:
    body = (Material("dielectric", ior=1.5) if material == "glass"
            else Material("rough_conductor", reflectance=(0.95, 0.75, 0.35), alpha=0.15))
    mats = {"wall": Material("diffuse", (0.6, 0.6, 0.6)), "floor": Material("diffuse", (0.45, 0.45, 0.5)),
            "body": body, "emitter": EMITTER_MATERIAL}
    major, minor, tilt = 0.5, 0.17, 30.0
    lift = major * math.sin(math.radians(tilt)) + minor + 1e-3  # rests on the floor
    room = g.box((-3, 0, -3), (3, 3, 3), inward=True, skip=("-y",))
    meshes = (
        g.mesh("room", room, "wall"),
        g.mesh("floor", g.rect((0, 0, 0), (6, 6), "+y"), "floor"),
        g.mesh("torus", g.torus((0.0, lift, 0.0), major, minor, major_segments=72,
                                minor_segments=32, tilt_deg=tilt), "body"),
        g.mesh("light", g.rect((0, 2.995, -0.3), (1.4, 0.7), "-y"), "emitter",
               emission=(15.0, 15.0, 15.0)),
    )
    return Scene(name="torus", camera=Camera((0.0, 1.9, 2.9), (0.0, 0.3, 0.0), fov=36.0),
                 materials=mats, meshes=meshes, resolution=(128, 128), max_depth=10,
                 description=f"{material} torus in a closed room under a rectangular ceiling light",
                 parameters={"material": material})


# --------------------------------------------------------------------------------------------
# ajar


def _ajar(opening_deg: float) -> Scene:
    mats = {"wall": Material("diffuse", (0.7, 0.7, 0.7)), "floor": Material("diffuse", (0.5, 0.45, 0.4)),
            "door": Material("diffuse", (0.55, 0.38, 0.22)), "block": Material("diffuse", (0.3, 0.4, 0.6)),
            "emitter": EMITTER_MATERIAL}
    e = 0.02  # overlap into neighbouring walls, so that no crack lets light leak along an edge
    t = 0.05  # half thickness of the dividing wall at x = 0
    room = g.box((-4, 0, -2), (4, 2.5, 2), inward=True, skip=("-y",))
    # dividing wall with a doorway z in [-0.5, 0.5], y in [0, 2]; faces inside other walls skipped
    wall_a = g.box((-t, -e, -2 - e), (t, 2.5 + e, -0.5), skip=("-y", "+y", "-z"))
    wall_b = g.box((-t, -e, 0.5), (t, 2.5 + e, 2 + e), skip=("-y", "+y", "+z"))
    lintel = g.box((-t, 2.0, -0.5 - e), (t, 2.5 + e, 0.5 + e), skip=("+y", "-z", "+z"))
    # the door, hinged at z = 0.5, swung into the lit room by opening_deg: the gap is at z = -0.5
    door = g.box((-0.025, -e, -1.0), (0.025, 2.0 + e, 0.0), skip=("-y", "+y"))
    door = g.transform(door, rotate_y_deg=opening_deg, translate=(0.0, 0.0, 0.5))
    meshes = (
        g.mesh("room", room, "wall"),
        g.mesh("floor", g.rect((0, 0, 0), (8, 4), "+y"), "floor"),
        g.mesh("wall_a", wall_a, "wall"),
        g.mesh("wall_b", wall_b, "wall"),
        g.mesh("lintel", lintel, "wall"),
        g.mesh("door", door, "door"),
        g.mesh("block", g.box((0.9, 0.0, -1.5), (1.5, 0.5, -0.9), skip=("-y",)), "block"),
        # in the far room, facing away from the gap (-x): all light reaching the camera room is
        # reflected off the far room's walls first and then squeezes through the gap
        g.mesh("light", g.rect((-0.9, 1.3, -0.2), (0.8, 0.8), "-x"), "emitter",
               emission=(400.0, 370.0, 300.0)),
    )
    return Scene(name="ajar", camera=Camera((3.8, 1.4, 1.7), (0.0, 0.8, -0.5), fov=50.0),
                 materials=mats, meshes=meshes, resolution=(128, 128), max_depth=12,
                 description="two rooms joined by a door ajar; the light, in the far room, faces "
                             "away from the gap (Veach-door-like)",
                 parameters={"opening_deg": opening_deg})


# --------------------------------------------------------------------------------------------
# box


def _box(glass_roughness: float, light_size: float) -> Scene:
    radiance = BOX_LIGHT_POWER / light_size**2  # equal power for every light size
    mats = {"wall": Material("diffuse", (0.7, 0.7, 0.7)), "floor": Material("diffuse", (0.5, 0.5, 0.5)),
            "red": Material("diffuse", RED), "green": Material("diffuse", GREEN),
            "glass": Material("rough_dielectric", ior=1.5, alpha=glass_roughness),
            "emitter": EMITTER_MATERIAL}
    s = 8.0
    meshes = (
        g.mesh("walls", g.box((-s / 2, 0, -s / 2), (s / 2, s, s / 2), inward=True,
                              skip=("-y", "-x", "+x")), "wall"),
        g.mesh("floor", g.rect((0, 0, 0), (s, s), "+y"), "floor"),
        g.mesh("left", g.rect((-s / 2, s / 2, 0), (s, s), "+x"), "red"),
        g.mesh("right", g.rect((s / 2, s / 2, 0), (s, s), "-x"), "green"),
        g.mesh("glass", g.uv_sphere((0.0, 1.601, 0.0), 1.6, rings=32, segments=64), "glass"),
        g.mesh("light", g.rect((0, s - 0.01, 0), (light_size, light_size), "-y"), "emitter",
               emission=(radiance, radiance, radiance)),
    )
    return Scene(name="box", camera=Camera((0.0, 4.0, 3.9), (0.0, 2.0, 0.0), fov=60.0),
                 materials=mats, meshes=meshes, resolution=(128, 128), max_depth=12,
                 description="rough glass sphere in a closed box under a square ceiling light of "
                             "equal power for every size",
                 parameters={"glass_roughness": glass_roughness, "light_size": light_size})


BUILTIN_SCENES: dict[str, BuiltinScene] = {
    "cornell": BuiltinScene("cornell", "diffuse Cornell box", _cornell),
    "caustic": BuiltinScene("caustic", "glass sphere, small light: a caustic on the floor", _caustic),
    "torus": BuiltinScene("torus", "glass or glossy torus under a rectangular light", _torus, {
        "material": SceneParameter("glass", "the torus: smooth glass or a glossy (GGX 0.15) metal",
                                   kind=str, choices=("glass", "glossy")),
    }),
    "ajar": BuiltinScene("ajar", "Veach-door-like: two rooms joined by a narrow gap", _ajar, {
        "opening_deg": SceneParameter(15.0, "door opening angle in degrees (the gap's width)",
                                      low=0.0, high=90.0),
    }),
    "box": BuiltinScene("box", "rough glass sphere in a box, equal-power light of variable size", _box, {
        "glass_roughness": SceneParameter(1 / 256, "GGX alpha of the glass (the authors used "
                                          "1/2048, 1/256, 1/32)", low=0.0, high=1.0),
        "light_size": SceneParameter(1.0, "side of the square light; radiance = 80 / size^2 "
                                     "(the authors used 0.25, 1, 4 with radiance 1280, 80, 5)",
                                     low=0.0, high=7.0),
    }),
}


def builtin_scene(name: str, **params: Any) -> Scene:
    """Build a built-in scene.

    Parameters
    ----------
    name : str
        One of :data:`BUILTIN_SCENES` (``cornell``, ``caustic``, ``torus``, ``ajar``, ``box``).
    **params
        The scene's parameters (see ``BUILTIN_SCENES[name].parameters``); missing ones take their
        defaults.

    Returns
    -------
    Scene
        With ``parameters`` holding every parameter's value (defaults included).

    Raises
    ------
    StudyError
        Unknown scene or parameter, or a value out of range; the message names the allowed values.
    """
    if name not in BUILTIN_SCENES:
        raise StudyError(f"scene name = {name!r} is not a built-in scene; allowed values: "
                         f"{', '.join(BUILTIN_SCENES)} (or give file = \"...\" for a renderer's "
                         "own scene file)")
    scene = BUILTIN_SCENES[name](**params)
    return scene
