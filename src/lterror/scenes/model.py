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

MaterialKind = Literal["diffuse", "dielectric", "rough_dielectric", "conductor", "rough_conductor"]


@dataclass(frozen=True)
class Material:
    """A surface's scattering.

    kind
        ``diffuse`` (Lambertian, ``reflectance``), ``dielectric`` (smooth glass, ``ior``),
        ``rough_dielectric`` (GGX microfacet glass, ``ior`` and ``alpha``), ``conductor`` (perfect
        mirror tinted by ``reflectance``), ``rough_conductor`` (GGX metal, ``reflectance`` and
        ``alpha``).
    alpha
        GGX roughness (the microfacet distribution's alpha, not squared).
    """

    kind: MaterialKind
    reflectance: tuple[float, float, float] = (0.5, 0.5, 0.5)
    ior: float = 1.5
    alpha: float = 0.1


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
