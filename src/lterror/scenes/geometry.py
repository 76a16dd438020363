"""Procedural triangle-mesh helpers for the built-in scenes.

Every function returns ``(vertices, faces, normals)`` with ``vertices`` ``(V, 3)`` float64,
``faces`` ``(F, 3)`` int32 wound counter-clockwise seen from the front (the side the surface
normal points to, see :mod:`lterror.scenes.model`) and ``normals`` either ``None`` (flat shading)
or ``(V, 3)`` unit per-vertex normals. :func:`mesh` wraps such a triple into a
:class:`~lterror.scenes.model.Mesh`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from lterror.scenes.model import Mesh

Geometry = tuple[np.ndarray, np.ndarray, "np.ndarray | None"]


def quad(corner: Sequence[float], edge_u: Sequence[float], edge_v: Sequence[float]) -> Geometry:
    """A parallelogram ``corner + s*edge_u + t*edge_v``, s, t in [0, 1].

    Its front (normal) is ``edge_u x edge_v``: seen from there, ``edge_u`` then ``edge_v`` turn
    counter-clockwise.
    """
    c, u, v = (np.asarray(a, dtype=np.float64) for a in (corner, edge_u, edge_v))
    if np.linalg.norm(np.cross(u, v)) == 0:
        raise ValueError("quad: edge_u and edge_v are parallel (degenerate quad)")
    verts = np.array([c, c + u, c + u + v, c + v])
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return verts, faces, None


def rect(center: Sequence[float], size: tuple[float, float], normal: str) -> Geometry:
    """An axis-aligned rectangle facing ``normal`` (one of ``+x -x +y -y +z -z``).

    ``size`` is the extent along the two other axes in x, y, z order.
    """
    axes = {"x": 0, "y": 1, "z": 2}
    if len(normal) != 2 or normal[0] not in "+-" or normal[1] not in axes:
        raise ValueError(f"rect: normal must be one of +x -x +y -y +z -z, got {normal!r}")
    n = axes[normal[1]]
    a, b = [i for i in range(3) if i != n]
    ea = np.zeros(3)
    eb = np.zeros(3)
    ea[a], eb[b] = size
    # (a, b, n) cyclic gives ea x eb along +n
    if np.cross(ea, eb)[n] * (1 if normal[0] == "+" else -1) < 0:
        ea, eb = eb, ea
    c = np.asarray(center, dtype=np.float64)
    return quad(c - 0.5 * (ea + eb), ea, eb)


def box(lo: Sequence[float], hi: Sequence[float], *, inward: bool = False,
        skip: Sequence[str] = ()) -> Geometry:
    """An axis-aligned box from corner ``lo`` to ``hi`` made of six rectangles.

    inward
        Normals point into the box (a room seen from inside) instead of out of it.
    skip
        Faces to leave out, named by their outward normal (``"+y"`` is the top).
    """
    lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if np.any(hi_ <= lo_):
        raise ValueError(f"box: hi {tuple(hi_)} must exceed lo {tuple(lo_)} on every axis")
    centre, size = 0.5 * (lo_ + hi_), hi_ - lo_
    parts = []
    for axis, name in enumerate("xyz"):
        other = [size[i] for i in range(3) if i != axis]
        for sign in "+-":
            if sign + name in skip:
                continue
            c = centre.copy()
            c[axis] = hi_[axis] if sign == "+" else lo_[axis]
            facing = ("-" if sign == "+" else "+") if inward else sign
            parts.append(rect(c, (other[0], other[1]), facing + name))
    return merge(*parts)


def uv_sphere(center: Sequence[float], radius: float, *, rings: int = 24,
              segments: int = 48) -> Geometry:
    """A UV sphere with outward, smooth (analytic) vertex normals."""
    if rings < 2 or segments < 3:
        raise ValueError("uv_sphere: need rings >= 2 and segments >= 3")
    theta = np.linspace(0.0, np.pi, rings + 1)
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    # poles are single vertices so that no degenerate triangles appear
    ring_t = theta[1:-1]
    st, ct = np.sin(ring_t)[:, None], np.cos(ring_t)[:, None]
    body = np.stack([st * np.cos(phi), np.broadcast_to(ct, (len(ring_t), segments)),
                     st * np.sin(phi)], axis=-1).reshape(-1, 3)
    normals = np.vstack([[0.0, 1.0, 0.0], body, [0.0, -1.0, 0.0]])
    top, bottom = 0, len(normals) - 1

    def idx(r: int, s: int) -> int:  # r: ring 0 .. rings-2
        return 1 + r * segments + s % segments

    faces = []
    for s in range(segments):
        # outward-facing CCW: seen from outside, going +phi is clockwise around +y when viewed
        # from above, hence the index order below (checked by the tests)
        faces.append([top, idx(0, s + 1), idx(0, s)])
        faces.append([bottom, idx(rings - 2, s), idx(rings - 2, s + 1)])
        for r in range(rings - 2):
            a, b, c, d = idx(r, s), idx(r, s + 1), idx(r + 1, s + 1), idx(r + 1, s)
            faces.append([a, b, c])
            faces.append([a, c, d])
    verts = np.asarray(center, dtype=np.float64) + radius * normals
    return verts, np.asarray(faces, dtype=np.int32), normals


def torus(center: Sequence[float], major: float, minor: float, *, major_segments: int = 64,
          minor_segments: int = 32, tilt_deg: float = 0.0) -> Geometry:
    """A torus around the y axis (then tilted about x by ``tilt_deg``), smooth outward normals."""
    if not 0 < minor < major:
        raise ValueError("torus: need 0 < minor < major")
    u = np.linspace(0.0, 2 * np.pi, major_segments, endpoint=False)[:, None]
    v = np.linspace(0.0, 2 * np.pi, minor_segments, endpoint=False)[None, :]
    ring = np.stack([np.cos(u) * np.ones_like(v), np.zeros_like(u * v), np.sin(u) * np.ones_like(v)], -1)
    normals = np.stack([np.cos(v) * np.cos(u), np.sin(v) * np.ones_like(u), np.cos(v) * np.sin(u)], -1)
    verts = major * ring + minor * normals
    verts, normals = verts.reshape(-1, 3), normals.reshape(-1, 3)
    m, n = major_segments, minor_segments
    faces = []
    for i in range(m):
        for j in range(n):
            a, b = i * n + j, ((i + 1) % m) * n + j
            c, d = ((i + 1) % m) * n + (j + 1) % n, i * n + (j + 1) % n
            faces.append([a, d, c])
            faces.append([a, c, b])
    if tilt_deg:
        t = np.radians(tilt_deg)
        rot = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
        verts, normals = verts @ rot.T, normals @ rot.T
    return verts + np.asarray(center, dtype=np.float64), np.asarray(faces, dtype=np.int32), normals


def merge(*parts: Geometry) -> Geometry:
    """Concatenate geometries into one (normals kept only if every part has them)."""
    verts, faces, normals, offset = [], [], [], 0
    for v, f, n in parts:
        verts.append(v)
        faces.append(f + offset)
        normals.append(n)
        offset += len(v)
    n_all = None if any(n is None for n in normals) else np.vstack(normals)
    return np.vstack(verts), np.vstack(faces).astype(np.int32), n_all


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit geometric normals of the faces, from the winding (front side)."""
    p = vertices[faces]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def mesh(name: str, geometry: Geometry, material: str, *,
         emission: tuple[float, float, float] | None = None) -> Mesh:
    """Wrap a geometry triple into a :class:`~lterror.scenes.model.Mesh`."""
    v, f, n = geometry
    return Mesh(name=name, vertices=np.ascontiguousarray(v, dtype=np.float64),
                faces=np.ascontiguousarray(f, dtype=np.int32), material=material,
                normals=None if n is None else np.ascontiguousarray(n, dtype=np.float64),
                emission=None if emission is None else tuple(float(x) for x in emission))


def transform(geometry: Geometry, *, rotate_y_deg: float = 0.0,
              translate: Sequence[float] = (0.0, 0.0, 0.0)) -> Geometry:
    """Rotate about the y axis (right-handed: +x turns towards -z), then translate."""
    v, f, n = geometry
    t = np.radians(rotate_y_deg)
    rot = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    v2 = v @ rot.T + np.asarray(translate, dtype=np.float64)
    return v2, f, None if n is None else n @ rot.T


def facing_quad(center: Sequence[float], normal: Sequence[float], size: tuple[float, float]) -> Geometry:
    """A rectangle of ``size`` centred at ``center`` whose front faces ``normal`` (any direction)."""
    nz = np.asarray(normal, dtype=np.float64)
    nz = nz / np.linalg.norm(nz)
    helper = np.array([0.0, 1.0, 0.0]) if abs(nz[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, nz)
    u /= np.linalg.norm(u)
    v = np.cross(nz, u)  # u x v = nz
    c = np.asarray(center, dtype=np.float64)
    eu, ev = size[0] * u, size[1] * v
    return quad(c - 0.5 * (eu + ev), eu, ev)
