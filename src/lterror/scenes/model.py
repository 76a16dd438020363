"""The renderer-neutral scene description.

A built-in scene is described once in this form (triangle meshes, a few material kinds, area
lights, a pinhole camera); each renderer backend translates it to its own representation, so the
same scene renders the same in Mitsuba 3 and LuxCoreRender.

Conventions
-----------
- Right-handed world coordinates, y up; lengths in arbitrary units.
- Colours are linear RGB triples.
- An emitter is a mesh with ``emission`` set: a one-sided area light that emits its radiance (in
  linear RGB) from the side its face normals point to (counter-clockwise winding seen from that
  side).
- ``Camera.fov`` is the full field of view in degrees along the *smaller* image axis.
- ``max_depth`` counts path segments as Mitsuba 3 does: 1 = emitters seen directly, 2 = direct
  lighting, -1 = unlimited.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

MaterialKind = Literal["diffuse", "dielectric", "rough_dielectric", "conductor", "rough_conductor", "glossy"]

#: every material kind, in the order the docs list them; a backend translates each or refuses it by
#: name (a ``RenderError`` naming the kind and the kinds it translates)
MATERIAL_KINDS: tuple[str, ...] = ("diffuse", "dielectric", "rough_dielectric", "conductor",
                                   "rough_conductor", "glossy")


@dataclass(frozen=True)
class Material:
    """A surface's scattering.

    kind
        ``diffuse`` (Lambertian, ``reflectance``), ``dielectric`` (smooth glass, ``ior``),
        ``rough_dielectric`` (GGX microfacet glass, ``ior`` and ``alpha``), ``conductor`` (perfect
        mirror tinted by ``reflectance``), ``rough_conductor`` (GGX metal, ``reflectance`` and
        ``alpha``), ``glossy`` (a glazed tile: see below).
    reflectance
        Linear RGB albedo (``diffuse``, ``glossy``'s base) or tint (conductors; constant at every
        angle, no Fresnel term).
    ior
        Dielectrics: the index of refraction on the *back* side of the surface (the interior, away
        from the normal).
    exterior_ior
        Dielectrics: the index on the *front* side (the normal's side), 1.0 (air) by default.
        Nested dielectrics are modelled as one surface per interface with the two indices of the
        media it separates, e.g. glass (1.5) holding a liquid (1.33): the glass's inner wall below
        the liquid level is ``Material("dielectric", ior=1.5, exterior_ior=1.33)`` with normals
        into the liquid, the liquid's free surface ``ior=1.33`` (exterior air). Refraction uses the
        ratio ``ior / exterior_ior``; there are no volumes and no priorities. Added for the
        ``bottle`` scene (issue 18).
    alpha
        GGX roughness (the microfacet distribution's alpha, not squared): ``rough_dielectric``,
        ``rough_conductor`` and ``glossy``'s specular lobe.
    specular
        ``glossy`` only: the weight ``w`` of a linear blend
        ``f = (1 - w) * f_diffuse(reflectance) + w * f_ggx(alpha)``, where ``f_ggx`` is a white
        GGX conductor with reflectance 1 at every angle (a ``rough_conductor`` of reflectance
        (1, 1, 1)). Energy-conserving for ``0 <= w <= 1``; no Fresnel weighting, so that every
        renderer's blend of a Lambertian and a GGX lobe computes the same BSDF (Mitsuba 3
        ``blendbsdf``, LuxCore ``mix``, Cycles' Mix Shader of Diffuse and Glossy). Added for the
        ``bathroom`` scene's tiles (issue 18).
    """

    kind: MaterialKind
    reflectance: tuple[float, float, float] = (0.5, 0.5, 0.5)
    ior: float = 1.5
    alpha: float = 0.1
    exterior_ior: float = 1.0
    specular: float = 0.0


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh.

    vertices : (V, 3) float64; faces : (F, 3) int32 (counter-clockwise seen from the front);
    normals : optional (V, 3) per-vertex shading normals (smooth shading), else flat.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    material: str
    normals: np.ndarray | None = None
    emission: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Camera:
    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 40.0


@dataclass(frozen=True)
class Scene:
    """A complete built-in scene.

    resolution is ``(width, height)``; ``parameters`` records the values the scene was built with
    (for manifests and reports).
    """

    name: str
    camera: Camera
    materials: dict[str, Material]
    meshes: tuple[Mesh, ...]
    resolution: tuple[int, int] = (128, 128)
    max_depth: int = 8
    description: str = ""
    parameters: dict = field(default_factory=dict)

    def emitters(self) -> tuple[Mesh, ...]:
        return tuple(m for m in self.meshes if m.emission is not None)

    def with_resolution(self, width: int, height: int) -> "Scene":
        from dataclasses import replace

        return replace(self, resolution=(int(width), int(height)))
