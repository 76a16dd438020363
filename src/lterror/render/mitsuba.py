"""Mitsuba 3 backend: built-in scenes through ``mi.load_dict``, or a Mitsuba XML scene file.

Variant
    ``llvm_ad_rgb`` (2-3x faster than ``scalar_rgb`` on a CPU) needs libLLVM 17 or newer. Dr.Jit
    loads libLLVM when ``drjit`` is imported and, with LLVM 15 (Debian 12), the process aborts at
    the first render (``LLVM ERROR: Cannot select ... fminimum``), which cannot be caught. So the
    library is checked *before* ``drjit`` is imported (:func:`configure_llvm`): the one named by
    ``DRJIT_LIBLLVM_PATH`` if set, else the newest system libLLVM >= 17, which is then pinned
    through ``DRJIT_LIBLLVM_PATH``. Without one, the backend falls back to ``scalar_rgb`` with a
    one-line notice on stderr.
Pixel filter
    ``box`` by default: Mitsuba's default Gaussian filter spreads each sample over neighbouring
    pixels, which correlates their errors and shows up as a fall-off at high frequencies in the
    error spectrum, although the algorithm's error is white.
Output
    Images are returned as numpy arrays, never written through Mitsuba (after
    ``dr.set_thread_count(1)`` Mitsuba's own EXR writer deadlocks); the study runner writes them
    with :func:`lterror.io.write_exr`.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re
import sys
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lterror.errors import RenderError
from lterror.io.atomic import atomic_path
from lterror.render.base import Option, OptionError, RenderBackend, RenderResult, check_scene
from lterror.scenes.model import Material, Mesh, Scene

INTEGRATORS = ("path", "volpath", "ptracer")
SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
PIXEL_FILTERS = ("box", "tent", "gaussian")
VARIANTS = ("auto", "llvm_ad_rgb", "scalar_rgb")
LLVM_MIN_MAJOR = 17
#: Debian/Ubuntu's libllvm19 package; preferred when present
PREFERRED_LLVM = ("/usr/lib/x86_64-linux-gnu/libLLVM-19.so.1", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
                  "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
LLVM_GLOBS = ("/usr/lib/x86_64-linux-gnu/libLLVM*.so*", "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
              "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/local/lib/libLLVM*.so*", "/usr/lib/wsl/lib/libLLVM*.so*")
SEED_LIMIT = 2**32  # Mitsuba's samplers take a 32-bit seed


# ------------------------------------------------------------------------------------------
# LLVM detection (must run before drjit is imported)


@dataclass(frozen=True)
class LLVMStatus:
    """Which libLLVM Dr.Jit uses (or would use) and whether ``llvm_ad_rgb`` may run on it."""

    usable: bool
    path: str | None
    version: int | None
    reason: str


def llvm_library_version(path: str) -> int | None:
    """Major version of a libLLVM shared library, from its (resolved) file name or, failing
    that, from ``LLVMGetVersion`` (LLVM >= 16); ``None`` if unknown."""
    for name in (os.path.basename(path), os.path.basename(os.path.realpath(path))):
        m = re.match(r"libLLVM(?:-(\d+)|\.so\.(\d+))", name)
        if m:
            return int(m.group(1) or m.group(2))
    try:
        lib = ctypes.CDLL(path, mode=os.RTLD_LOCAL)
        get = lib.LLVMGetVersion
    except (OSError, AttributeError):
        return None  # not loadable, or older than 16 (no LLVMGetVersion)
    major, minor, patch = ctypes.c_uint(), ctypes.c_uint(), ctypes.c_uint()
    get(ctypes.byref(major), ctypes.byref(minor), ctypes.byref(patch))
    return int(major.value)


def _loaded_llvm() -> str | None:
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                part = line.split()[-1]
                if "/libLLVM" in part:
                    return part
    except OSError:
        pass
    return None


def find_llvm() -> LLVMStatus:
    """Find the libLLVM Dr.Jit will load, without side effects."""
    if "drjit" in sys.modules:
        loaded = _loaded_llvm()
        if loaded is None:
            return LLVMStatus(False, None, None, "drjit was imported without any libLLVM")
        v = llvm_library_version(loaded)
        ok = v is not None and v >= LLVM_MIN_MAJOR
        return LLVMStatus(ok, loaded, v, f"drjit already loaded {loaded} (LLVM {v})")
    env = os.environ.get("DRJIT_LIBLLVM_PATH", "")
    if env:
        if not os.path.exists(env):
            return LLVMStatus(False, env, None, f"DRJIT_LIBLLVM_PATH={env} does not exist")
        v = llvm_library_version(env)
        ok = v is not None and v >= LLVM_MIN_MAJOR
        return LLVMStatus(ok, env, v, f"DRJIT_LIBLLVM_PATH={env} (LLVM {v})")
    candidates = [p for p in PREFERRED_LLVM if os.path.exists(p)]
    for pattern in LLVM_GLOBS:
        candidates += sorted(glob.glob(pattern))
    best: tuple[int, str] | None = None
    for p in candidates:
        v = llvm_library_version(p)
        if v is not None and v >= LLVM_MIN_MAJOR and (best is None or v > best[0]):
            best = (v, p)
    if best is None:
        found = sorted({f"{os.path.basename(p)}" for p in candidates}) or ["none"]
        return LLVMStatus(False, None, None, f"no libLLVM >= {LLVM_MIN_MAJOR} found (found: "
                          f"{', '.join(found)})")
    return LLVMStatus(True, best[1], best[0], f"{best[1]} (LLVM {best[0]})")


_LLVM_STATUS: LLVMStatus | None = None


def configure_llvm() -> LLVMStatus:
    """Detect libLLVM once per process and pin the chosen library via ``DRJIT_LIBLLVM_PATH``.

    Must run before ``drjit`` is first imported to have any effect on which library is loaded;
    :func:`_mitsuba` calls it before importing Mitsuba.
    """
    global _LLVM_STATUS
    if _LLVM_STATUS is None:
        status = find_llvm()
        if status.usable and "drjit" not in sys.modules and not os.environ.get("DRJIT_LIBLLVM_PATH"):
            os.environ["DRJIT_LIBLLVM_PATH"] = status.path
        _LLVM_STATUS = status
    return _LLVM_STATUS


_NOTICE_SHOWN = False


def _mitsuba():
    """Import Mitsuba with a checked libLLVM and a silent logger; returns ``(mi, dr)``."""
    configure_llvm()
    import drjit as dr
    import mitsuba as mi

    return mi, dr


def select_variant(requested: str = "auto") -> str:
    """Set and return the Mitsuba variant for ``requested`` (``auto``, ``llvm_ad_rgb``,
    ``scalar_rgb``). ``auto`` uses ``llvm_ad_rgb`` when a usable libLLVM was found, else falls back
    to ``scalar_rgb`` with a one-line notice on stderr.

    Raises
    ------
    RenderError
        ``llvm_ad_rgb`` was asked for explicitly but cannot run on this machine.
    """
    global _NOTICE_SHOWN
    if requested not in VARIANTS:
        raise OptionError("variant", f"variant = {requested!r} is not allowed; allowed values: {', '.join(VARIANTS)}")
    status = configure_llvm()
    mi, dr = _mitsuba()
    variant = "scalar_rgb" if requested == "scalar_rgb" else "llvm_ad_rgb"
    if variant == "llvm_ad_rgb":
        problem = None
        if not status.usable:
            problem = status.reason
        elif "llvm_ad_rgb" not in mi.variants():
            problem = "this Mitsuba build has no llvm_ad_rgb variant"
        elif not dr.has_backend(dr.JitBackend.LLVM):
            problem = f"Dr.Jit could not initialise its LLVM backend with {status.path}"
        if problem:
            if requested == "llvm_ad_rgb":
                raise RenderError(f"variant = 'llvm_ad_rgb' cannot run here: {problem}; install "
                                  f"libLLVM >= {LLVM_MIN_MAJOR} (Debian/Ubuntu: apt-get install libllvm19) "
                                  "or set DRJIT_LIBLLVM_PATH to it, or use variant = 'scalar_rgb'")
            if not _NOTICE_SHOWN:
                print(f"lterror: mitsuba uses scalar_rgb (slower): {problem}; install libLLVM >= "
                      f"{LLVM_MIN_MAJOR} (apt-get install libllvm19) for llvm_ad_rgb", file=sys.stderr)
                _NOTICE_SHOWN = True
            variant = "scalar_rgb"
    if mi.variant() != variant:
        mi.set_variant(variant)
    # Mitsuba logs to stdout in colour; errors still arrive as Python exceptions
    mi.logger().clear_appenders()
    return variant


# ------------------------------------------------------------------------------------------
# neutral scene -> Mitsuba description (shared by the dict loader and the XML writer)


def _rgb(value) -> dict:
    return {"type": "rgb", "value": [float(x) for x in value]}


def bsdf_spec(material: Material) -> dict:
    """The Mitsuba BSDF (as a ``load_dict`` dict) for a neutral material."""
    k = material.kind
    if k == "diffuse":
        return {"type": "diffuse", "reflectance": _rgb(material.reflectance)}
    if k == "dielectric":
        return {"type": "dielectric", "int_ior": float(material.ior), "ext_ior": 1.0}
    if k == "rough_dielectric":
        return {"type": "roughdielectric", "distribution": "ggx", "alpha": float(material.alpha),
                "int_ior": float(material.ior), "ext_ior": 1.0}
    if k == "conductor":
        return {"type": "conductor", "material": "none",
                "specular_reflectance": _rgb(material.reflectance)}
    if k == "rough_conductor":
        return {"type": "roughconductor", "material": "none", "distribution": "ggx",
                "alpha": float(material.alpha), "specular_reflectance": _rgb(material.reflectance)}
    raise RenderError(f"material kind {k!r} has no Mitsuba translation")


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


# ------------------------------------------------------------------------------------------
# XML: export of built-in scenes, and loading of user scene files with the study's settings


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


# ------------------------------------------------------------------------------------------
# the backend


def _check_options(**opts: Any) -> None:
    """Check the declared allowed values of these options (``key=value``)."""
    for key, value in opts.items():
        MitsubaBackend.option(key).check(value, "mitsuba")


#: samplers that draw independent samples; the others are stratified or low-discrepancy point sets
INDEPENDENT_SAMPLERS = ("independent",)


class MitsubaBackend(RenderBackend):
    """Mitsuba 3 in the worker's own process.

    Algorithm keys: ``integrator`` (``path``, ``volpath``, ``ptracer``; default ``path``),
    ``sampler`` (``independent``, ``stratified``, ``multijitter``, ``orthogonal``, ``ldsampler``;
    default ``independent``), ``max_depth`` (default: the scene's), and the options ``variant``
    (``auto``, ``llvm_ad_rgb``, ``scalar_rgb``), ``pixel_filter`` (``box``, ``tent``,
    ``gaussian``; default ``box``) and ``rr_depth`` (depth at which Russian roulette starts;
    Mitsuba's default 5).

    Samplers other than ``independent`` round the budget up (e.g. ``stratified`` 5 -> 9,
    ``multijitter`` 5 -> 6, ``ldsampler`` 5 -> 16): :attr:`RenderResult.spp` is the budget
    Mitsuba actually rendered. Quasi-Monte Carlo samplers' error does not fall as 1/time, so
    per-second figures for them describe the runs' own budget only (METHOD.md section 4).
    """

    name = "mitsuba"
    options = (
        Option("integrator", "choice", "path", "the integrator plugin", choices=INTEGRATORS),
        Option("sampler", "choice", "independent", "the sampler plugin (all but independent round the "
               "budget up)", choices=SAMPLERS),
        Option("max_depth", "integer", None, "longest path, in segments", minimum=1, also=(-1,),
               default_doc="the scene's"),
        Option("spp", "integer", None, "samples per pixel (or target_seconds)", minimum=1),
        Option("variant", "choice", "auto", "Mitsuba variant (auto: llvm_ad_rgb when a libLLVM >= 17 is "
               "found, else scalar_rgb)", choices=VARIANTS),
        Option("pixel_filter", "choice", "box", "the film's reconstruction filter", choices=PIXEL_FILTERS),
        Option("rr_depth", "integer", None, "depth at which Russian roulette starts", minimum=1,
               default_doc="Mitsuba's (5)"),
    )

    def __init__(self) -> None:
        self._scene = None
        self._variant: str | None = None
        self._threads = 1
        self._warm_spp = 1
        self._info: dict[str, Any] = {}

    @classmethod
    def validate(cls, algorithm: dict[str, Any], *, threads: int = 1) -> None:
        cls.check_options(algorithm)

    @classmethod
    def facts(cls, algorithm: dict[str, Any]) -> dict[str, Any]:
        integrator, sampler = cls.value(algorithm, "integrator"), cls.value(algorithm, "sampler")
        kind = None
        if sampler in SAMPLERS:
            kind = "independent" if sampler in INDEPENDENT_SAMPLERS else "qmc"
        # path, volpath and ptracer are unbiased
        return {"integrator": integrator, "sampler": sampler, "sampler_kind": kind,
                "consistent_biased": False if integrator in INTEGRATORS else None}

    @classmethod
    def check_available(cls) -> None:
        try:
            _mitsuba()  # about 0.5 s, once per process
        except Exception as exc:  # a missing or broken wheel: ImportError, or OSError from a library
            raise RenderError(f"Mitsuba 3 cannot be imported ({type(exc).__name__}: {exc}); install it: "
                              "pip install 'mitsuba>=3.5'") from None

    @classmethod
    def version(cls) -> str:
        mi, _ = _mitsuba()
        variant = mi.variant() or select_variant("auto")
        return f"mitsuba {mi.__version__} ({variant})"

    def prepare(self, scene: Any, algorithm: dict[str, Any], *, resolution: tuple[int, int] | None,
                threads: int) -> None:
        """Load the scene once with the algorithm's settings.

        ``resolution`` ``(width, height)`` overrides the scene's film size; ``None`` keeps the
        built-in scene's own or, for an XML file, the file's ``<film>`` size (the size rendered
        is recorded in every run's ``extra`` as ``width`` and ``height``).
        """
        self.validate(algorithm)
        if not (isinstance(threads, int) and threads >= 1):
            raise RenderError(f"threads = {threads!r}: need a positive integer")
        self._variant = select_variant(self.value(algorithm, "variant"))
        mi, dr = _mitsuba()
        # one pool serves both variants' render loops; pin it to the worker's share of the cores
        dr.set_thread_count(threads)
        self._threads = threads
        opts = dict(integrator=self.value(algorithm, "integrator"), sampler=self.value(algorithm, "sampler"),
                    spp=int(algorithm.get("spp", 1)), max_depth=algorithm.get("max_depth"),
                    resolution=None if resolution is None else (int(resolution[0]), int(resolution[1])),
                    pixel_filter=self.value(algorithm, "pixel_filter"), rr_depth=algorithm.get("rr_depth"))
        try:
            if isinstance(scene, Scene):
                self._scene = mi.load_dict(mitsuba_dict(scene, **opts))
            elif isinstance(scene, (str, Path)):
                path = Path(scene)
                if not path.is_file():
                    raise RenderError(f"{path}: no such Mitsuba scene file")
                text = _xml_with_settings(path, **opts)
                resolver = mi.file_resolver()
                resolver.prepend(str(path.resolve().parent))
                self._scene = mi.load_string(text)
            else:
                raise RenderError(f"scene of type {type(scene).__name__}: give a built-in Scene or "
                                  "the path of a Mitsuba XML file")
        except RenderError:
            raise
        except Exception as exc:  # Mitsuba reports scene errors as RuntimeError with its message
            raise RenderError(f"mitsuba could not load the scene {getattr(scene, 'name', scene)}: {exc}") from None
        self._warm_spp = opts["spp"]
        width, height = (int(x) for x in self._scene.sensors()[0].film().crop_size())
        self._info = {**self.facts(algorithm), "variant": self._variant, "pixel_filter": opts["pixel_filter"],
                      "width": width, "height": height}

    def warmup(self, spp: int | None = None) -> None:
        """Render once, untimed, at the algorithm's budget (or ``spp``): Dr.Jit compiles a kernel
        per budget, and a warm-up at another spp would leave that compilation in the first run."""
        self.render(seed=0, spp=int(spp or self._warm_spp))

    def render(self, *, seed: int, spp: int) -> RenderResult:
        if self._scene is None:
            raise RenderError("MitsubaBackend.render() called before prepare()")
        if not (isinstance(seed, int) and 0 <= seed < SEED_LIMIT):
            raise RenderError(f"seed = {seed!r}: Mitsuba takes seeds in [0, 2^32)")
        if not (isinstance(spp, int) and spp >= 1):
            raise RenderError(f"spp = {spp!r}: need a positive integer")
        mi, dr = _mitsuba()
        if mi.variant() != self._variant:  # another backend in this process switched it
            raise RenderError(f"the Mitsuba variant changed to {mi.variant()} after prepare(); "
                              "use one variant per worker process")
        wall0, cpu0 = time.perf_counter(), time.process_time()
        try:
            img = mi.render(self._scene, seed=seed, spp=spp)
            image = np.array(img, dtype=np.float32)  # forces the JIT kernels to run and sync
        except Exception as exc:
            raise RenderError(f"mitsuba render failed (seed {seed}, spp {spp}): {exc}") from None
        seconds = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        real_spp = int(self._scene.sensors()[0].sampler().sample_count())
        if image.ndim == 2:
            image = image[..., None]
        if image.shape[2] == 1:
            image = np.repeat(image, 3, axis=2)
        image = np.ascontiguousarray(image[..., :3])
        return RenderResult(image=image, seconds=seconds, cpu_seconds=cpu, threads=self._threads,
                            spp=real_spp, extra=dict(self._info))

    def close(self) -> None:
        self._scene = None
