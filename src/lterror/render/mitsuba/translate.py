"""A neutral :class:`~lterror.scenes.model.Scene` as Mitsuba plugin specs: the ``mi.load_dict``
dictionary of a built-in scene (meshes filled in memory), and the BSDF, integrator and sampler
specs the XML writer shares."""

from __future__ import annotations

from typing import Any

import numpy as np

from lterror.errors import RenderError
from lterror.render.base import check_scene
from lterror.render.mitsuba.variants import _mitsuba
from lterror.scenes.model import MATERIAL_KINDS, Material, Mesh, Scene

INTEGRATORS = ("path", "volpath", "ptracer")
SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
PIXEL_FILTERS = ("box", "tent", "gaussian")


def _rgb(value) -> dict:
    return {"type": "rgb", "value": [float(x) for x in value]}


def bsdf_spec(material: Material) -> dict:
    """The Mitsuba BSDF (as a ``load_dict`` dict) for a neutral material.

    Dielectrics: ``int_ior`` is the model's ``ior`` (the side away from the normal), ``ext_ior``
    its ``exterior_ior``; Mitsuba refracts with their ratio, which is what a nested interface
    (glass holding a liquid) needs. ``glossy``: ``blendbsdf`` with ``weight = specular`` of a
    ``diffuse`` (``bsdf_0``) and a white GGX ``roughconductor`` (``bsdf_1``, ``material = none``:
    reflectance 1 at every angle), as the model defines it.
    """
    k = material.kind
    if k == "diffuse":
        return {"type": "diffuse", "reflectance": _rgb(material.reflectance)}
    if k == "dielectric":
        return {"type": "dielectric", "int_ior": float(material.ior), "ext_ior": float(material.exterior_ior)}
    if k == "rough_dielectric":
        return {"type": "roughdielectric", "distribution": "ggx", "alpha": float(material.alpha),
                "int_ior": float(material.ior), "ext_ior": float(material.exterior_ior)}
    if k == "conductor":
        return {"type": "conductor", "material": "none",
                "specular_reflectance": _rgb(material.reflectance)}
    if k == "rough_conductor":
        return {"type": "roughconductor", "material": "none", "distribution": "ggx",
                "alpha": float(material.alpha), "specular_reflectance": _rgb(material.reflectance)}
    if k == "glossy":
        return {"type": "blendbsdf", "weight": float(material.specular),
                "bsdf_0": {"type": "diffuse", "reflectance": _rgb(material.reflectance)},
                "bsdf_1": {"type": "roughconductor", "material": "none", "distribution": "ggx",
                           "alpha": float(material.alpha), "specular_reflectance": _rgb((1.0, 1.0, 1.0))}}
    raise RenderError(f"material kind {k!r} has no Mitsuba translation (lterror's Mitsuba backend "
                      f"translates {', '.join(MATERIAL_KINDS)})")


def integrator_spec(integrator: str, max_depth: int, rr_depth: int | None = None) -> dict:
    spec: dict[str, Any] = {"type": integrator, "max_depth": int(max_depth)}
    if rr_depth is not None:
        spec["rr_depth"] = int(rr_depth)
    return spec


def sampler_spec(sampler: str, spp: int) -> dict:
    return {"type": sampler, "sample_count": int(spp)}


def _mi_mesh(mi, m: Mesh, bsdf, emitter):
    props = mi.Properties()
    props["bsdf"] = bsdf
    if emitter is not None:
        props["emitter"] = emitter
    mesh = mi.Mesh(m.name, len(m.vertices), len(m.faces), props=props,
                   has_vertex_normals=m.normals is not None)
    params = mi.traverse(mesh)

    def put(key: str, data: np.ndarray) -> None:
        # the buffer type differs per variant (a JIT array or a scalar dynamic array)
        params[key] = type(params[key])(data)

    put("vertex_positions", np.ravel(m.vertices).astype(np.float32))
    put("faces", np.ravel(m.faces).astype(np.uint32))
    if m.normals is not None:
        put("vertex_normals", np.ravel(m.normals).astype(np.float32))
    params.update()
    return mesh


def mitsuba_dict(scene: Scene, *, integrator: str = "path", sampler: str = "independent",
                 spp: int = 4, max_depth: int | None = None, resolution: tuple[int, int] | None = None,
                 pixel_filter: str = "box", rr_depth: int | None = None) -> dict:
    """Translate a neutral :class:`Scene` into a ``mi.load_dict`` dictionary.

    Needs a Mitsuba variant to be set (see :func:`select_variant`): meshes become ``mi.Mesh``
    objects filled in memory.
    """
    mi, _ = _mitsuba()
    check_scene(scene)
    width, height = resolution or scene.resolution
    cam = scene.camera
    d: dict[str, Any] = {
        "type": "scene",
        "integrator": integrator_spec(integrator, scene.max_depth if max_depth is None else max_depth,
                                      rr_depth),
        "sensor": {
            "type": "perspective", "fov": float(cam.fov), "fov_axis": "smaller",
            "to_world": mi.ScalarTransform4f().look_at(origin=list(cam.origin), target=list(cam.target),
                                                       up=list(cam.up)),
            "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                     "pixel_format": "rgb", "rfilter": {"type": pixel_filter}},
            "sampler": sampler_spec(sampler, spp),
        },
    }
    bsdfs = {name: mi.load_dict(bsdf_spec(mat)) for name, mat in scene.materials.items()}
    for i, m in enumerate(scene.meshes):
        emitter = None
        if m.emission is not None:
            emitter = mi.load_dict({"type": "area", "radiance": _rgb(m.emission)})
        d[f"mesh_{i:03d}_{m.name}"] = _mi_mesh(mi, m, bsdfs[m.material], emitter)
    return d
