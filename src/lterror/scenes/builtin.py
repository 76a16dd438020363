"""The built-in procedural scenes: ``cornell``, ``caustic``, ``torus``, ``ajar``, ``box``, ``bottle``
and ``bathroom``.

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

    ``kind`` is ``float``, ``str`` or ``bool``; floats must lie in ``(low, high]``, strings in
    ``choices``, booleans be ``true`` or ``false`` (a TOML boolean, not a string or a number).
    """

    default: Any
    description: str
    kind: type = float
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()

    def allowed(self) -> str:
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        return f"a number in ({self.low:g}, {self.high:g}]"

    def check(self, scene: str, name: str, value: Any) -> Any:
        if self.kind is bool:
            if not isinstance(value, bool):
                raise StudyError(f"scene {scene!r}: {name} = {value!r} is not allowed; allowed values: "
                                 f"{self.allowed()} (a boolean, e.g. {name} = {str(self.default).lower()})")
            return value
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


# --------------------------------------------------------------------------------------------
# bottle


#: power of the ``bottle`` scene's light in radiance x area (equal for every light_size)
BOTTLE_LIGHT_POWER = 10.0
#: indices of refraction of the bottle's glass and of its liquid (water)
GLASS_IOR, LIQUID_IOR = 1.5, 1.33


def _bottle(liquid: bool, light_size: float) -> Scene:
    radiance = BOTTLE_LIGHT_POWER / light_size**2
    table_top = 0.75
    mats = {"wall": Material("diffuse", (0.45, 0.5, 0.58)), "floor": Material("diffuse", (0.35, 0.33, 0.3)),
            "table": Material("diffuse", (0.62, 0.58, 0.52)),
            # one material per interface, named by the media on its two sides (model.Material)
            "glass_air": Material("dielectric", ior=GLASS_IOR),
            "glass_liquid": Material("dielectric", ior=GLASS_IOR, exterior_ior=LIQUID_IOR),
            "liquid_air": Material("dielectric", ior=LIQUID_IOR),
            "emitter": EMITTER_MATERIAL}
    shell = g.bottle(radius=0.13, neck_radius=0.045, body_height=0.3, shoulder_height=0.43, height=0.58,
                     wall=0.012, bottom=0.03, level=0.2 if liquid else None)
    # standing on the table (1e-4 above, so the bottom and the table top never coincide)

    def lift(geo):
        return g.transform(geo, translate=(0.1, table_top + 1e-4, -0.1))

    room = g.box((-2.0, 0.0, -2.0), (2.0, 2.6, 2.0), inward=True, skip=("-y",))
    meshes = [
        g.mesh("room", room, "wall"),
        g.mesh("floor", g.rect((0, 0, 0), (4, 4), "+y"), "floor"),
        g.mesh("table", g.box((-0.9, table_top - 0.04, -0.7), (0.9, table_top, 0.5), skip=("-y",)), "table"),
    ]
    meshes += [g.mesh(f"leg_{i}", g.box((x - 0.03, 0.0, z - 0.03), (x + 0.03, table_top - 0.04, z + 0.03),
                                       skip=("-y", "+y")), "table")
               for i, (x, z) in enumerate(((-0.8, -0.6), (0.8, -0.6), (-0.8, 0.4), (0.8, 0.4)))]
    meshes.append(g.mesh("bottle", lift(shell["outer"]), "glass_air"))
    meshes.append(g.mesh("bottle_inside", lift(shell["inner_dry"]), "glass_air"))
    if liquid:
        meshes.append(g.mesh("bottle_wet", lift(shell["inner_wet"]), "glass_liquid"))
        meshes.append(g.mesh("liquid", lift(shell["liquid"]), "liquid_air"))
    # small, above left, aimed at the bottle's body: the caustic falls on the table to the right
    light_pos, aim = (-0.9, 1.75, 0.25), (0.1, table_top + 0.15, -0.1)
    meshes.append(g.mesh("light", g.facing_quad(light_pos, tuple(a - p for a, p in zip(aim, light_pos)),
                                                (light_size, light_size)), "emitter",
                         emission=(radiance, radiance, radiance)))
    return Scene(name="bottle", camera=Camera((0.35, 1.3, 1.55), (0.12, 0.92, -0.1), fov=32.0),
                 materials=mats, meshes=tuple(meshes), resolution=(128, 128), max_depth=16,
                 description="a glass bottle (IOR 1.5) holding a liquid (IOR 1.33) on a table, lit by a "
                             "small area light: caustics through nested dielectrics",
                 parameters={"liquid": liquid, "light_size": light_size})


# --------------------------------------------------------------------------------------------
# bathroom


def _bathroom(tile_roughness: float, mirror: bool) -> Scene:
    w, h, d = 2.4, 2.5, 2.4  # x, y, z; the camera stands near the open-looking front wall (+z)
    wainscot = 1.3  # wall tiles up to here
    tile_base = (0.82, 0.84, 0.86)
    mats = {"paint": Material("diffuse", (0.75, 0.73, 0.68)), "grout": Material("diffuse", (0.4, 0.4, 0.4)),
            "floor_dark": Material("glossy", (0.18, 0.2, 0.24), alpha=tile_roughness, specular=0.25),
            "floor_light": Material("glossy", (0.7, 0.7, 0.68), alpha=tile_roughness, specular=0.25),
            "wall_tile": Material("glossy", tile_base, alpha=min(1.0, 4 * tile_roughness), specular=0.2),
            "ceramic": Material("glossy", (0.85, 0.85, 0.83), alpha=0.05, specular=0.15),
            "cabinet": Material("diffuse", (0.45, 0.32, 0.22)), "door": Material("diffuse", (0.12, 0.2, 0.35)),
            "shade": Material("diffuse", (0.8, 0.78, 0.74)),
            "mirror": Material("conductor", reflectance=(0.9, 0.9, 0.9)),
            "emitter": EMITTER_MATERIAL}
    hx, hz = w / 2, d / 2
    eps = 0.002  # tiles stand this far in front of the grout
    room = g.box((-hx, 0.0, -hz), (hx, h, hz), inward=True)
    floor_a, floor_b = g.tiles((0, eps, 0), (w, d), "+y", tile=0.3, gap=0.008)
    # the four walls' tiled part, each as (facing, centre at the wall, size) and, eps in front of
    # its grout, as a checkerboard of 0.15 tiles
    wainscots = (("+z", (0, wainscot / 2, -hz), (w, wainscot)), ("-z", (0, wainscot / 2, hz), (w, wainscot)),
                 ("+x", (-hx, wainscot / 2, 0), (wainscot, d)), ("-x", (hx, wainscot / 2, 0), (wainscot, d)))

    def off_wall(normal, centre, distance):
        c = list(centre)
        c["xyz".index(normal[1])] += distance if normal[0] == "+" else -distance
        return tuple(c)

    grout_walls = g.merge(*(g.rect(off_wall(n, c, eps / 2), size, n) for n, c, size in wainscots))
    walls = [t for n, c, size in wainscots for t in g.tiles(off_wall(n, c, eps), size, n, tile=0.15, gap=0.006)]
    # the basin: a cabinet against the back wall, a ceramic bowl standing on it
    cab_top = 0.8
    cabinet = g.box((-0.45, 0.0, -hz), (0.45, cab_top, -hz + 0.5), skip=("-y", "-z"))
    bowl_outer = [(0.0, 0.0), (0.12, 0.0), (0.2, 0.04), (0.24, 0.1), (0.25, 0.16)]
    bowl_inner = [(0.23, 0.16), (0.225, 0.11), (0.19, 0.06), (0.1, 0.03), (0.0, 0.03)]
    bowl = g.merge(g.lathe(bowl_outer, segments=48), g.lathe([(0.25, 0.16), (0.23, 0.16)], segments=48, smooth=False),
                   g.lathe(bowl_inner, segments=48))
    bowl = g.transform(bowl, translate=(0.0, cab_top + 1e-4, -hz + 0.26))
    # the fixture: a light strip on a ledge above the mirror facing the ceiling, hidden from the
    # room by the ledge's front lip: the room is lit by the ceiling and the walls, not directly
    # (the strip keeps >= 0.1 from the walls and the lip: LuxCore and Mitsuba disagree by ~1 % on
    # walls that graze a light within a few cm, measured with the strip 3 cm from the wall)
    ledge_y, ledge_d = 1.95, 0.32
    ledge = g.box((-0.45, ledge_y - 0.03, -hz), (0.45, ledge_y, -hz + ledge_d), skip=("-z",))
    lip = g.box((-0.45, ledge_y, -hz + ledge_d - 0.02), (0.45, ledge_y + 0.1, -hz + ledge_d), skip=("-y",))
    meshes = [
        g.mesh("room", room, "paint"),
        g.mesh("grout_floor", g.rect((0, 0, 0), (w, d), "+y"), "grout"),
        g.mesh("floor_tiles_dark", floor_a, "floor_dark"),
        g.mesh("floor_tiles_light", floor_b, "floor_light"),
        g.mesh("grout_walls", grout_walls, "grout"),
        g.mesh("wall_tiles", g.merge(*walls), "wall_tile"),
        g.mesh("cabinet", cabinet, "cabinet"),
        g.mesh("basin", bowl, "ceramic"),
        g.mesh("ledge", g.merge(ledge, lip), "shade"),
        # behind the camera, seen in the mirror
        g.mesh("door", g.rect((-0.75, 1.0, hz - 0.01), (0.8, 2.0), "-z"), "door"),
        g.mesh("light", g.rect((0, ledge_y + 0.005, -hz + 0.15), (0.7, 0.08), "+y"), "emitter",
               emission=(150.0, 138.0, 112.0)),
    ]
    if mirror:
        meshes.append(g.mesh("mirror", g.rect((0, 1.45 + 0.05, -hz + 0.01), (0.8, 0.7), "+z"), "mirror"))
    return Scene(name="bathroom", camera=Camera((0.75, 1.45, hz - 0.15), (-0.1, 1.0, -hz), fov=62.0),
                 materials=mats, meshes=tuple(meshes), resolution=(128, 128), max_depth=12,
                 description="a small tiled bathroom (glossy tiles of two roughnesses), a mirror and a "
                             "basin, lit indirectly by a light strip hidden on a ledge",
                 parameters={"tile_roughness": tile_roughness, "mirror": mirror})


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
    "bottle": BuiltinScene("bottle", "glass bottle holding a liquid: caustics through nested dielectrics",
                           _bottle, {
        "liquid": SceneParameter(True, "whether the bottle holds a liquid (IOR 1.33, a flat surface) up to "
                                 "a third of its height; false: an empty bottle", kind=bool),
        "light_size": SceneParameter(0.2, f"side of the square light; radiance = {BOTTLE_LIGHT_POWER:g} / "
                                     "size^2 (equal power for every size)", low=0.0, high=1.0),
    }),
    "bathroom": BuiltinScene("bathroom", "tiled bathroom lit indirectly by a hidden light strip", _bathroom, {
        "tile_roughness": SceneParameter(0.05, "GGX alpha of the floor tiles; the wall tiles have 4x this "
                                         "(at most 1)", low=0.0, high=1.0),
        "mirror": SceneParameter(True, "whether a mirror hangs above the basin (false: bare wall)", kind=bool),
    }),
}


def builtin_scene(name: str, **params: Any) -> Scene:
    """Build a built-in scene.

    Parameters
    ----------
    name : str
        One of :data:`BUILTIN_SCENES` (``cornell``, ``caustic``, ``torus``, ``ajar``, ``box``,
        ``bottle``, ``bathroom``).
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
