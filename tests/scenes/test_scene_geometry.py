"""Geometry helpers: windings (front = counter-clockwise = normal side), normals, validation."""

import numpy as np
import pytest

from lterror.scenes import geometry as g


@pytest.mark.parametrize("normal", ["+x", "-x", "+y", "-y", "+z", "-z"])
def test_rect_faces_its_normal(normal):
    v, f, n = g.rect((1, 2, 3), (2, 4), normal)
    axis = "xyz".index(normal[1])
    want = np.zeros(3)
    want[axis] = 1 if normal[0] == "+" else -1
    assert n is None
    np.testing.assert_allclose(g.face_normals(v, f), [want, want])
    np.testing.assert_allclose(v.mean(axis=0), (1, 2, 3))
    others = [i for i in range(3) if i != axis]
    np.testing.assert_allclose(np.ptp(v, axis=0)[others], (2, 4))


def test_quad_degenerate_raises():
    with pytest.raises(ValueError, match="parallel"):
        g.quad((0, 0, 0), (1, 0, 0), (2, 0, 0))


@pytest.mark.parametrize("inward", [False, True])
def test_box_normals_point_out_or_in(inward):
    v, f, _ = g.box((0, 0, 0), (1, 2, 3), inward=inward)
    fn = g.face_normals(v, f)
    out = v[f].mean(axis=1) - (0.5, 1.0, 1.5)
    sign = np.sign(np.sum(fn * out, axis=1))
    assert len(f) == 12 and np.all(sign == (-1 if inward else 1))


def test_box_skip_leaves_out_faces():
    v, f, _ = g.box((0, 0, 0), (1, 1, 1), skip=("+y", "-z"))
    fn = g.face_normals(v, f)
    assert len(f) == 8
    assert not np.any(np.all(np.isclose(fn, (0, 1, 0)), axis=1))
    assert not np.any(np.all(np.isclose(fn, (0, 0, -1)), axis=1))


def test_sphere_outward_and_smooth():
    c = np.array([0.5, 1.0, -2.0])
    v, f, n = g.uv_sphere(c, 0.7, rings=8, segments=12)
    np.testing.assert_allclose(np.linalg.norm(v - c, axis=1), 0.7)
    np.testing.assert_allclose(n, (v - c) / 0.7, atol=1e-12)
    fn = g.face_normals(v, f)
    assert np.all(np.sum(fn * (v[f].mean(axis=1) - c), axis=1) > 0)
    assert len(f) == 2 * 12 * (8 - 1)
    # closed surface: every edge is shared by exactly two faces, in opposite directions
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    directed = {tuple(e) for e in edges}
    assert len(directed) == len(edges) and all((b, a) in directed for a, b in directed)


def test_torus_outward_and_closed():
    v, f, n = g.torus((0, 1, 0), 1.0, 0.25, major_segments=16, minor_segments=8, tilt_deg=40)
    fn = g.face_normals(v, f)
    assert np.all(np.sum(fn * n[f].mean(axis=1), axis=1) > 0)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    directed = {tuple(e) for e in edges}
    assert len(directed) == len(edges) and all((b, a) in directed for a, b in directed)
    with pytest.raises(ValueError):
        g.torus((0, 0, 0), 0.2, 0.5)


def test_transform_and_facing_quad():
    v, f, n = g.transform(g.uv_sphere((1, 0, 0), 0.1, rings=4, segments=6), rotate_y_deg=90,
                          translate=(0, 1, 0))
    np.testing.assert_allclose(v.mean(axis=0), (0, 1, -1), atol=1e-12)  # +x turns towards -z
    for d in [(1, 2, 3), (0, -1, 0), (0, 1, 0)]:
        v, f, _ = g.facing_quad((0, 0, 0), d, (0.5, 0.25))
        want = np.asarray(d) / np.linalg.norm(d)
        np.testing.assert_allclose(g.face_normals(v, f), [want, want], atol=1e-12)
        e1, e2 = v[1] - v[0], v[3] - v[0]
        assert np.isclose(np.linalg.norm(e1) * np.linalg.norm(e2), 0.125)


def test_merge_and_mesh():
    a = g.rect((0, 0, 0), (1, 1), "+y")
    b = g.uv_sphere((0, 1, 0), 0.5, rings=4, segments=6)
    v, f, n = g.merge(a, b)
    assert n is None and len(v) == 4 + len(b[0]) and f.max() == len(v) - 1
    m = g.mesh("s", b, "glass", emission=(1, 2, 3))
    assert m.faces.dtype == np.int32 and m.vertices.dtype == np.float64 and m.emission == (1.0, 2.0, 3.0)


def test_preview_tonemap_is_exposure_then_srgb(tmp_path):
    from lterror.io.images import read_image
    from lterror.report.images import tonemap
    from lterror.scenes.preview import write_png

    x = np.array([[[0.0, 0.0031308, 0.5]], [[1.0, 2.0, -1.0]]], dtype=np.float32)
    t, _ = tonemap(x, exposure=0.0)
    assert t.dtype == np.uint8 and t[0, 0, 0] == 0 and t[1, 0, 0] == 255 and t[1, 0, 1] == 255
    assert t[1, 0, 2] == 0 and t[0, 0, 1] == round(0.0031308 * 12.92 * 255)
    assert t[0, 0, 2] == round((1.055 * 0.5 ** (1 / 2.4) - 0.055) * 255)  # 188
    assert tonemap(x, exposure=1.0)[0][0, 0, 2] == 255  # one stop up: 0.5 -> 1
    write_png(tmp_path / "p.png", x, 0.0)
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG" and len(list(tmp_path.iterdir())) == 1
    with pytest.raises(Exception, match="8-bit"):
        read_image(tmp_path / "p.png")  # previews can never be fed back into an analysis


# ----------------------------------------------------------------------------------------------
# lathe, bottle and tiles (issue 18)


def _welded_edges(*parts):
    """Directed edges of the merged parts, vertices identified by position (seams between lathes
    share positions, not indices)."""
    v, f, _ = g.merge(*parts)
    _, ids = np.unique(np.round(v, 9), axis=0, return_inverse=True)
    f = ids.reshape(-1)[f]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return edges, {tuple(e) for e in edges}


def _closed_and_oriented(*parts) -> bool:
    """Every edge shared by exactly two faces, in opposite directions (a closed, consistently
    oriented surface)."""
    edges, directed = _welded_edges(*parts)
    return len(directed) == len(edges) and all((b, a) in directed for a, b in directed)


def _flip(geo):
    v, f, n = geo
    return v, f[:, ::-1].copy(), None if n is None else -n


def test_lathe_faces_right_of_the_walking_direction():
    # walked up at r = 1: faces out; walked down: faces the axis; a pole at either end
    up = g.lathe([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)], segments=12)
    v, f, n = up
    fn = g.face_normals(v, f)
    centre = v[f].mean(axis=1) - (0.0, 0.5, 0.0)
    assert np.all(np.sum(fn * centre, axis=1) > 0), "a closed cylinder walked up faces out"
    assert _closed_and_oriented(up)
    # smooth normals agree with the faces' side, and poles are single vertices (no zero areas)
    assert np.all(np.sum(fn * n[f].mean(axis=1), axis=1) > 0)
    p = v[f]
    assert (0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)).min() > 1e-6
    down = g.lathe([(1.0, 1.0), (1.0, 0.0)], segments=12)
    dn = g.face_normals(down[0], down[1])
    assert np.all(np.sum(dn[:, [0, 2]] * down[0][down[1]].mean(axis=1)[:, [0, 2]], axis=1) < 0)
    with pytest.raises(ValueError, match="axis"):
        g.lathe([(1, 0), (0, 0.5), (1, 1)])
    with pytest.raises(ValueError, match="coincide"):
        g.lathe([(1, 0), (1, 0), (1, 1)])


@pytest.mark.parametrize("level", [None, 0.2])
def test_bottle_glass_and_liquid_are_closed(level):
    parts = g.bottle(radius=0.13, neck_radius=0.045, body_height=0.3, shoulder_height=0.43, height=0.58,
                     wall=0.012, bottom=0.03, level=level, segments=24)
    glass = [parts["outer"], parts["inner_dry"]] + ([parts["inner_wet"]] if level else [])
    # the glass is one closed shell facing out of the glass, with the wall's thickness
    assert _closed_and_oriented(*glass)
    v = parts["outer"][0]
    assert np.isclose(np.hypot(v[:, 0], v[:, 2]).max(), 0.13) and np.isclose(v[:, 1].max(), 0.58)
    inner = parts["inner_dry"][0]
    assert np.isclose(np.hypot(inner[:, 0], inner[:, 2]).max(), 0.13 - 0.012)
    if level is None:
        assert set(parts) == {"outer", "inner_dry"}
        return
    # the liquid: its free surface (facing up, out of the liquid) and the wet wall (facing into
    # the liquid, out of the glass) enclose it exactly, sharing the ring at the level
    assert _closed_and_oriented(parts["liquid"], _flip(parts["inner_wet"]))
    lv, lf, _ = parts["liquid"]
    np.testing.assert_allclose(lv[:, 1], level)
    np.testing.assert_allclose(g.face_normals(lv, lf), np.tile([0.0, 1.0, 0.0], (len(lf), 1)), atol=1e-12)
    wv = parts["inner_wet"][0]
    assert np.isclose(wv[:, 1].max(), level) and np.isclose(wv[:, 1].min(), 0.03)
    with pytest.raises(ValueError, match="level"):
        g.bottle(radius=0.13, neck_radius=0.045, body_height=0.3, shoulder_height=0.43, height=0.58,
                 wall=0.012, bottom=0.03, level=0.35)


def test_tiles_checkerboard_with_gaps():
    even, odd = g.tiles((0, 0, 0), (1.0, 0.6), "+y", tile=0.2, gap=0.01)
    assert len(even[1]) + len(odd[1]) == 2 * 5 * 3 and abs(len(even[1]) - len(odd[1])) <= 2
    for v, f, _ in (even, odd):
        np.testing.assert_allclose(g.face_normals(v, f), np.tile([0.0, 1.0, 0.0], (len(f), 1)))
        assert v[:, 0].min() >= -0.5 + 0.005 - 1e-12 and v[:, 2].max() <= 0.3 - 0.005 + 1e-12
    p = np.vstack([even[0], odd[0]])[np.vstack([even[1], odd[1] + len(even[0])])]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
    assert np.isclose(area, 15 * 0.19**2)
