"""A neutral :class:`~lterror.scenes.model.Scene` as a ``pyluxcore.Scene``: materials, camera,
meshes."""

from __future__ import annotations

from typing import Any

import numpy as np

from lterror.errors import RenderError
from lterror.render.base import check_scene
from lterror.scenes.model import MATERIAL_KINDS, Material, Scene


def _triple(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


def material_props(name: str, material: Material, emission=None) -> dict[str, Any]:
    """LuxCore scene properties (``scene.materials.<name>.*``) for a neutral material.

    ``rough_*``: LuxCore's ``uroughness`` u enters its microfacet distribution as
    ``roughness = u * v = u**2``, and its Schlick form ``r / (pi (1 + (r - 1) cos^2)^2)`` with
    ``r = alpha**2`` is exactly the GGX distribution: ``uroughness = vroughness = alpha``.
    Conductors: ``mirror`` reflects ``kr`` at every angle, as Mitsuba's ``material = none``
    conductor does; ``metal2`` takes a Fresnel texture (``fresnelcolor``, Schlick from ``kr``),
    which reaches 1 at grazing angles, where Mitsuba keeps the tint constant.

    Dielectrics: ``interiorior`` is the model's ``ior``, ``exteriorior`` its ``exterior_ior``
    (LuxCore refracts with their ratio; an explicit exteriorior takes the place of any volume's), so a nested interface
    (glass holding a liquid) is one surface. ``glossy``: a ``mix`` of ``matte`` (``material1``)
    and ``metal2`` (``material2``) with ``amount = specular`` (LuxCore's mix evaluates, samples and
    weighs ``(1 - amount) material1 + amount material2``); the metal's ``fresnelcolor`` of
    ``kr = 1`` is Schlick's ``1 + 0 (1 - cos)^5 = 1`` at every angle, the model's white GGX lobe,
    so the Fresnel difference of a tinted ``rough_conductor`` does not arise.
    """
    p = f"scene.materials.{name}."
    k = material.kind
    props: dict[str, Any] = {}
    if k == "diffuse":
        props.update({p + "type": "matte", p + "kd": _triple(material.reflectance)})
    elif k == "dielectric":
        props.update({p + "type": "glass", p + "kr": "1 1 1", p + "kt": "1 1 1",
                      p + "interiorior": float(material.ior), p + "exteriorior": float(material.exterior_ior)})
    elif k == "rough_dielectric":
        props.update({p + "type": "roughglass", p + "kr": "1 1 1", p + "kt": "1 1 1",
                      p + "interiorior": float(material.ior), p + "exteriorior": float(material.exterior_ior),
                      p + "uroughness": float(material.alpha), p + "vroughness": float(material.alpha)})
    elif k == "conductor":
        props.update({p + "type": "mirror", p + "kr": _triple(material.reflectance)})
    elif k == "rough_conductor":
        tex = f"scene.textures.{name}__fresnel."
        props.update({tex + "type": "fresnelcolor", tex + "kr": _triple(material.reflectance),
                      p + "type": "metal2", p + "fresnel": f"{name}__fresnel",
                      p + "uroughness": float(material.alpha), p + "vroughness": float(material.alpha)})
    elif k == "glossy":
        tex = f"scene.textures.{name}__fresnel."
        props.update({tex + "type": "fresnelcolor", tex + "kr": "1 1 1",
                      f"scene.materials.{name}__base.type": "matte",
                      f"scene.materials.{name}__base.kd": _triple(material.reflectance),
                      f"scene.materials.{name}__lobe.type": "metal2",
                      f"scene.materials.{name}__lobe.fresnel": f"{name}__fresnel",
                      f"scene.materials.{name}__lobe.uroughness": float(material.alpha),
                      f"scene.materials.{name}__lobe.vroughness": float(material.alpha),
                      p + "type": "mix", p + "material1": f"{name}__base", p + "material2": f"{name}__lobe",
                      p + "amount": float(material.specular)})
    else:
        raise RenderError(f"material kind {k!r} has no LuxCore translation (lterror's LuxCore backend "
                          f"translates {', '.join(MATERIAL_KINDS)})")
    if emission is not None:
        # radiance as given: gain 1, no power/efficacy normalisation; one-sided (LuxCore's
        # triangle lights emit on the side of the geometric normal, as the model wants)
        props.update({p + "emission": _triple(emission), p + "emission.gain": "1 1 1",
                      p + "emission.power": 0.0, p + "emission.efficency": 0.0})
    return props


def camera_props(scene: Scene, resolution: tuple[int, int]) -> dict[str, Any]:
    """Perspective camera with the model's fov on the smaller axis and Mitsuba's framing."""
    cam = scene.camera
    w, h = resolution
    s = min(w, h)
    px = 2.0 / s  # one pixel in screen-window units
    # fov spans screen extent [-1, 1]; put that on the smaller axis, shift by one pixel in y
    window = (-w / s, w / s, -h / s - px, h / s - px)
    return {"scene.camera.type": "perspective", "scene.camera.lookat.orig": _triple(cam.origin),
            "scene.camera.lookat.target": _triple(cam.target), "scene.camera.up": _triple(cam.up),
            "scene.camera.fieldofview": float(cam.fov), "scene.camera.screenwindow": _triple(window)}


def _to_properties(lux, mapping: dict[str, Any]):
    """A ``pyluxcore.Properties`` from a flat dict (space-separated strings become lists)."""
    props = lux.Properties()
    for key, value in mapping.items():
        if isinstance(value, str) and " " in value.strip():
            vals = [float(x) for x in value.split()]
        elif isinstance(value, (list, tuple)):
            vals = list(value)
        else:
            vals = [value]
        props.Set(lux.Property(key, vals))
    return props


def build_scene(lux, scene: Scene, resolution: tuple[int, int]):
    """A ``pyluxcore.Scene`` for a neutral scene."""
    check_scene(scene)
    lx = lux.Scene()
    props = dict(camera_props(scene, resolution))
    for name, mat in scene.materials.items():
        props.update(material_props(f"m_{name}", mat))
    # an emitter gets its own copy of its material, with the emission
    for i, m in enumerate(scene.meshes):
        if m.emission is not None:
            props.update(material_props(f"e{i}_{m.material}", scene.materials[m.material], m.emission))
    lx.Parse(_to_properties(lux, props))
    obj: dict[str, Any] = {}
    for i, m in enumerate(scene.meshes):
        shape = f"s{i}"
        verts = [tuple(map(float, v)) for v in np.asarray(m.vertices, dtype=np.float64)]
        faces = [tuple(map(int, f)) for f in np.asarray(m.faces, dtype=np.int64)]
        normals = None if m.normals is None else [tuple(map(float, n)) for n in np.asarray(m.normals)]
        lx.DefineMesh(shape, verts, faces, normals, None, None, None)
        mat = f"e{i}_{m.material}" if m.emission is not None else f"m_{m.material}"
        obj[f"scene.objects.o{i}.shape"] = shape
        obj[f"scene.objects.o{i}.material"] = mat
    lx.Parse(_to_properties(lux, obj))
    return lx
