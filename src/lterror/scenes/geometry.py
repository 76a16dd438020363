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


def lathe(profile: Sequence[Sequence[float]], *, segments: int = 64, smooth: bool = True,
          center: Sequence[float] = (0.0, 0.0, 0.0)) -> Geometry:
    """A surface of revolution: the polyline ``profile`` of ``(r, y)`` points swept about the y axis.

    The front (normal side) lies to the right of the walking direction in the ``(r, y)`` plane:
    a segment with tangent ``(dr, dy)`` has the normal ``(dy, -dr)``, so a profile walked upwards
    at a positive radius faces outwards and one walked downwards faces the axis. A point with
    ``r = 0`` is a pole (one vertex, a triangle fan), so no degenerate triangles appear.

    smooth
        Per-vertex normals averaged from the two adjacent segments (a point's normal is its
        segment's at the ends and at poles: the axis direction); else flat shading. To keep a crease
        (a bottle's bottom edge), sweep the pieces on either side separately and :func:`merge` them.

    The vertex ring of profile point ``k`` holds the angles ``2 pi j / segments``; two lathes of
    the same ``segments`` that share a profile point share its vertex positions exactly (a
    watertight seam, e.g. between a bottle's inner wall and its liquid's surface).
    """
    p = np.asarray(profile, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ValueError("lathe: profile must be a sequence of at least two (r, y) points")
    if segments < 3 or np.any(p[:, 0] < 0):
        raise ValueError("lathe: need segments >= 3 and radii r >= 0")
    if np.any(np.linalg.norm(np.diff(p, axis=0), axis=1) == 0):
        raise ValueError("lathe: two consecutive profile points coincide")
    if np.any(p[1:-1, 0] == 0):
        raise ValueError("lathe: only the first and the last profile point may lie on the axis")
    tangent = np.diff(p, axis=0)
    seg_n = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    seg_n /= np.linalg.norm(seg_n, axis=1, keepdims=True)
    pn = np.vstack([seg_n[:1], seg_n[:-1] + seg_n[1:], seg_n[-1:]])
    pn /= np.linalg.norm(pn, axis=1, keepdims=True)
    phi = 2 * np.pi * np.arange(segments) / segments
    c, s = np.cos(phi), np.sin(phi)
    verts, normals, ring = [], [], []
    for k, (r, y) in enumerate(p):
        start = len(verts)
        nr, ny = pn[k]
        if r == 0:  # pole: the normal is along the axis
            verts.append((0.0, y, 0.0))
            normals.append((0.0, float(np.sign(ny)) or 1.0, 0.0))
            ring.append([start] * segments)
            continue
        for j in range(segments):
            verts.append((r * c[j], y, r * s[j]))
            normals.append((nr * c[j], ny, nr * s[j]))
        ring.append(list(range(start, start + segments)))
    faces = []
    for k in range(len(p) - 1):
        a_ring, b_ring = ring[k], ring[k + 1]
        for j in range(segments):
            j1 = (j + 1) % segments
            a0, a1, b0, b1 = a_ring[j], a_ring[j1], b_ring[j], b_ring[j1]
            # the quad (a0, a1, b1, b0) as (a0, b0, b1) and (a0, b1, a1): counter-clockwise seen
            # from the (dy, -dr) side; at a pole one of the two degenerates and is left out
            if b0 != b1:
                faces.append([a0, b0, b1])
            if a0 != a1:
                faces.append([a0, b1, a1] if b0 != b1 else [a0, b0, a1])
    v = np.asarray(verts, dtype=np.float64) + np.asarray(center, dtype=np.float64)
    return v, np.asarray(faces, dtype=np.int32), np.asarray(normals, dtype=np.float64) if smooth else None


def disk_ring(center: Sequence[float], radius: float, *, segments: int = 64, up: bool = True) -> Geometry:
    """A flat disk at height ``center[1]`` facing +y (``up``) or -y, whose rim vertices are those
    of a :func:`lathe` ring of the same ``radius`` and ``segments`` (the two meet watertight)."""
    cy = float(center[1])
    prof = [(0.0, cy), (radius, cy)] if not up else [(radius, cy), (0.0, cy)]
    cx, cz = float(center[0]), float(center[2])
    return lathe(prof, segments=segments, smooth=False, center=(cx, 0.0, cz))


def tiles(center: Sequence[float], size: tuple[float, float], normal: str, *, tile: float,
          gap: float) -> tuple[Geometry, Geometry]:
    """Square tiles of side ``tile - gap`` on a grid of pitch ``tile`` covering an axis-aligned
    rectangle (as :func:`rect`: ``size`` along the two other axes in x, y, z order), split in a
    checkerboard into two geometries (``even``, ``odd``). Cells cut by the rectangle's edge are
    shortened; the gaps show whatever lies behind (the grout)."""
    axes = {"x": 0, "y": 1, "z": 2}
    n = axes[normal[1]]
    a, b = [i for i in range(3) if i != n]
    c = np.asarray(center, dtype=np.float64)
    lo = c[[a, b]] - 0.5 * np.asarray(size, dtype=np.float64)
    hi = lo + np.asarray(size, dtype=np.float64)
    counts = np.ceil((hi - lo) / tile - 1e-9).astype(int)
    parts: tuple[list, list] = ([], [])
    for i in range(counts[0]):
        for j in range(counts[1]):
            u0, v0 = lo[0] + i * tile + gap / 2, lo[1] + j * tile + gap / 2
            u1, v1 = min(lo[0] + (i + 1) * tile, hi[0]) - gap / 2, min(lo[1] + (j + 1) * tile, hi[1]) - gap / 2
            if u1 - u0 <= gap or v1 - v0 <= gap:
                continue
            centre = c.copy()
            centre[a], centre[b] = (u0 + u1) / 2, (v0 + v1) / 2
            parts[(i + j) % 2].append(rect(centre, (u1 - u0, v1 - v0), normal))
    return merge(*parts[0]), merge(*parts[1])


def bottle(*, radius: float, neck_radius: float, body_height: float, shoulder_height: float,
           height: float, wall: float, bottom: float, level: float | None = None,
           segments: int = 64, shoulder_points: int = 10) -> dict[str, Geometry]:
    """A bottle's glass shell (and its liquid's surface) as lathes about the y axis, standing at y = 0.

    The outer profile: a flat bottom of ``radius``, a straight body up to ``body_height``, a
    shoulder narrowing to ``neck_radius`` by ``shoulder_height`` (a half cosine, vertical at both
    ends, so body, shoulder and neck meet smoothly), the neck up to ``height`` and a flat lip. The
    inner profile is the outer one moved inwards by ``wall`` (the radii; the bottom is ``bottom``
    thick). Every surface's front faces out of the glass: the outer wall outwards, the inner wall
    towards the axis, the inner bottom up.

    With ``level`` (the liquid's height above y = 0, between ``bottom`` and ``body_height``) the
    inner wall is split there: ``"inner_dry"`` above, ``"inner_wet"`` below (with the inner
    bottom), and ``"liquid"`` is the liquid's flat free surface facing up, whose rim is the inner
    wall's vertex ring at ``level`` (watertight). Without ``level``, ``"inner_dry"`` is the whole
    inner wall and bottom.

    Returns
    -------
    dict
        ``"outer"`` (bottom, outer wall and lip), ``"inner_dry"``, and with ``level`` also
        ``"inner_wet"`` and ``"liquid"``.
    """
    if not (0 < wall < neck_radius < radius and 0 < bottom < body_height < shoulder_height < height):
        raise ValueError("bottle: need 0 < wall < neck_radius < radius and "
                         "0 < bottom < body_height < shoulder_height < height")
    if level is not None and not bottom < level < body_height:
        raise ValueError("bottle: the liquid level must lie between the bottom and the shoulder")
    u = np.linspace(0.0, 1.0, shoulder_points)[1:-1]
    shoulder = np.stack([radius + (neck_radius - radius) * 0.5 * (1 - np.cos(np.pi * u)),
                         body_height + (shoulder_height - body_height) * u], axis=1)
    side = np.vstack([[[radius, 0.0], [radius, body_height]], shoulder,
                      [[neck_radius, shoulder_height], [neck_radius, height]]])
    inner = side[::-1] - [wall, 0.0]  # walked down: faces the axis
    inner[-1, 1] = bottom

    def lathe_(prof, smooth=True):
        return lathe(prof, segments=segments, smooth=smooth)

    outer = merge(lathe_([(0.0, 0.0), (radius, 0.0)], False), lathe_(side),
                  lathe_([(neck_radius, height), (neck_radius - wall, height)], False))
    inner_bottom = [(radius - wall, bottom), (0.0, bottom)]
    if level is None:
        return {"outer": outer, "inner_dry": merge(lathe_(inner), lathe_(inner_bottom, False))}
    cut = int(np.searchsorted(-inner[:, 1], -level))  # inner walks down: first point below level
    dry = np.vstack([inner[:cut], [[radius - wall, level]]])
    wet = np.vstack([[[radius - wall, level]], inner[cut:]])
    return {"outer": outer, "inner_dry": lathe_(dry),
            "inner_wet": merge(lathe_(wet), lathe_(inner_bottom, False)),
            "liquid": disk_ring((0.0, level, 0.0), radius - wall, segments=segments, up=True)}
