"""Mitsuba XML: exporting a built-in scene (XML beside binary PLY meshes), and a user's scene file
with the study's integrator, sampler, film size and filter written in."""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from lterror.errors import RenderError
from lterror.io.atomic import atomic_path
from lterror.render.base import check_scene
from lterror.render.mitsuba.options import check_options as _check_options
from lterror.render.mitsuba.translate import (INTEGRATORS, PIXEL_FILTERS, SAMPLERS, _rgb, bsdf_spec,
                                              integrator_spec, sampler_spec)
from lterror.scenes.model import Mesh, Scene


def _xml_value(parent: ET.Element, name: str, value: Any) -> None:
    if isinstance(value, dict):
        if value.get("type") == "rgb":
            ET.SubElement(parent, "rgb", name=name, value=", ".join(f"{x:.9g}" for x in value["value"]))
            return
        el = ET.SubElement(parent, _xml_tag(value["type"]), type=value["type"], name=name)
        for k, v in value.items():
            if k != "type":
                _xml_value(el, k, v)
    elif isinstance(value, bool):
        ET.SubElement(parent, "boolean", name=name, value="true" if value else "false")
    elif isinstance(value, int):
        ET.SubElement(parent, "integer", name=name, value=str(value))
    elif isinstance(value, float):
        ET.SubElement(parent, "float", name=name, value=f"{value:.9g}")
    else:
        ET.SubElement(parent, "string", name=name, value=str(value))


def _xml_tag(plugin: str) -> str:
    if plugin in SAMPLERS:
        return "sampler"
    if plugin in PIXEL_FILTERS:
        return "rfilter"
    if plugin == "hdrfilm":
        return "film"
    if plugin == "area":
        return "emitter"
    if plugin in INTEGRATORS:
        return "integrator"
    return "bsdf"


def _plugin(tag: str, spec: dict, **values: str) -> ET.Element:
    """An XML element for a plugin spec; ``values`` replace attribute values (e.g. ``$spp``)."""
    el = ET.Element(tag, type=spec["type"])
    for k, v in spec.items():
        if k != "type":
            _xml_value(el, k, v)
    for child in el:
        if child.get("name") in values:
            child.set("value", values[child.get("name")])
    return el


def write_ply(path: str | os.PathLike, mesh: Mesh) -> None:
    """Write a mesh as a binary little-endian PLY file (positions, optional normals), atomically."""
    v = np.asarray(mesh.vertices, dtype="<f4")
    cols = [v] if mesh.normals is None else [v, np.asarray(mesh.normals, dtype="<f4")]
    verts = np.ascontiguousarray(np.hstack(cols), dtype="<f4")
    faces = np.zeros(len(mesh.faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = mesh.faces
    props = "property float x\nproperty float y\nproperty float z\n"
    if mesh.normals is not None:
        props += "property float nx\nproperty float ny\nproperty float nz\n"
    header = (f"ply\nformat binary_little_endian 1.0\ncomment lterror mesh {mesh.name}\n"
              f"element vertex {len(v)}\n{props}element face {len(faces)}\n"
              "property list uchar int vertex_indices\nend_header\n")
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(verts.tobytes())
        fh.write(faces.tobytes())


def write_mitsuba_xml(scene: Scene, path: str | os.PathLike, *, integrator: str = "path",
                      sampler: str = "independent", spp: int = 16, max_depth: int | None = None,
                      resolution: tuple[int, int] | None = None, pixel_filter: str = "box") -> Path:
    """Export a built-in scene as a Mitsuba 3 XML file, meshes as PLY files beside it.

    The file declares ``<default>`` parameters ``spp``, ``seed``, ``max_depth``, ``resx`` and
    ``resy``, so the ``mitsuba`` command renders it with, e.g.,
    ``mitsuba -D spp=4 -D seed=7 -o out.exr scene.xml``. Meshes go to ``<stem>_meshes/*.ply``
    (referenced relative to the XML file). All files are written atomically.

    Returns
    -------
    pathlib.Path
        The XML file's path.
    """
    _check_options(integrator=integrator, sampler=sampler, pixel_filter=pixel_filter)
    check_scene(scene)
    path = Path(path)
    mesh_dir = path.parent / f"{path.stem}_meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    width, height = resolution or scene.resolution
    depth = scene.max_depth if max_depth is None else max_depth
    root = ET.Element("scene", version="3.0.0")
    for name, value in (("spp", spp), ("seed", 0), ("max_depth", depth), ("resx", width), ("resy", height)):
        ET.SubElement(root, "default", name=name, value=str(int(value)))
    root.append(_plugin("integrator", integrator_spec(integrator, depth), max_depth="$max_depth"))
    cam = scene.camera
    sensor = ET.SubElement(root, "sensor", type="perspective")
    _xml_value(sensor, "fov", float(cam.fov))
    _xml_value(sensor, "fov_axis", "smaller")
    tr = ET.SubElement(sensor, "transform", name="to_world")
    ET.SubElement(tr, "lookat", origin=", ".join(f"{x:.9g}" for x in cam.origin),
                  target=", ".join(f"{x:.9g}" for x in cam.target), up=", ".join(f"{x:.9g}" for x in cam.up))
    smp = _plugin("sampler", sampler_spec(sampler, spp), sample_count="$spp")
    ET.SubElement(smp, "integer", name="seed", value="$seed")
    sensor.append(smp)
    film = ET.SubElement(sensor, "film", type="hdrfilm")
    ET.SubElement(film, "integer", name="width", value="$resx")
    ET.SubElement(film, "integer", name="height", value="$resy")
    _xml_value(film, "pixel_format", "rgb")
    ET.SubElement(film, "rfilter", type=pixel_filter)
    for name, mat in scene.materials.items():
        b = _plugin("bsdf", bsdf_spec(mat))
        b.set("id", f"mat-{name}")
        root.append(b)
    used: set[str] = set()
    for i, m in enumerate(scene.meshes):
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", m.name) or "mesh"
        fname = f"{i:03d}_{stem}.ply"
        used.add(fname)
        write_ply(mesh_dir / fname, m)
        shape = ET.SubElement(root, "shape", type="ply", id=f"shape-{i:03d}-{stem}")
        _xml_value(shape, "filename", f"{mesh_dir.name}/{fname}")
        if m.normals is None:
            # Mitsuba would otherwise compute smooth normals for a PLY without them
            _xml_value(shape, "face_normals", True)
        ET.SubElement(shape, "ref", id=f"mat-{m.material}")
        if m.emission is not None:
            em = ET.SubElement(shape, "emitter", type="area")
            _xml_value(em, "radiance", _rgb(m.emission))
    ET.indent(root)
    text = f"<!-- lterror built-in scene {scene.name!r} {scene.parameters} -->\n" + ET.tostring(root, encoding="unicode") + "\n"
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return path


def _xml_with_settings(path: Path, *, integrator: str, sampler: str, spp: int, max_depth: int | None,
                       resolution: tuple[int, int] | None, pixel_filter: str, rr_depth: int | None) -> str:
    """A Mitsuba XML scene file's text with the study's integrator, sampler, film size and filter.

    With ``resolution=None`` (the study sets none) the file's own film size is kept.
    """
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise RenderError(f"{path}: cannot read the Mitsuba scene file ({exc})") from None
    if root.tag != "scene":
        raise RenderError(f"{path}: the root element is <{root.tag}>, a Mitsuba scene file has <scene>")
    old_depth = None
    for el in root.findall("integrator"):
        for child in el.iter("integer"):
            if child.get("name") == "max_depth":
                old_depth = child.get("value")
        root.remove(el)
    integ = _plugin("integrator", integrator_spec(integrator, max_depth if max_depth is not None else 8, rr_depth))
    if max_depth is None:
        for child in integ:
            if child.get("name") == "max_depth":
                if old_depth is None:
                    integ.remove(child)  # Mitsuba's default
                else:
                    child.set("value", old_depth)
    root.append(integ)  # after any <default> it may refer to
    sensor = root.find("sensor")
    if sensor is None:
        raise RenderError(f"{path}: no <sensor> at the top level of the scene file; lterror sets the "
                          "sampler, film size and pixel filter there, so define the sensor in this file")
    for el in sensor.findall("sampler"):
        sensor.remove(el)
    sensor.append(_plugin("sampler", sampler_spec(sampler, spp)))
    film = sensor.find("film")
    if film is None:
        film = ET.SubElement(sensor, "film", type="hdrfilm")
    for el in list(film):
        if el.tag == "rfilter" or (resolution is not None and el.get("name") in ("width", "height")):
            film.remove(el)
    if resolution is not None:
        ET.SubElement(film, "integer", name="width", value=str(int(resolution[0])))
        ET.SubElement(film, "integer", name="height", value=str(int(resolution[1])))
    ET.SubElement(film, "rfilter", type=pixel_filter)
    return ET.tostring(root, encoding="unicode")
