"""LuxCoreRender backend (``pyluxcore``): path tracing, bidirectional path tracing, vertex
connection and merging, light tracing; random, Sobol and Metropolis (PSSMLT) samplers.

Facts about pyluxcore 2.11.2 this module handles (measured; see ``docs/luxcore.md``):

- ``import pyluxcore`` prints to stdout and preloads TBB's malloc replacement
  (``libtbbmalloc_proxy``) into the process; importing Mitsuba after that aborts the process
  (``free(): invalid pointer``). The extension module is therefore loaded directly, without the
  package's ``__init__`` (:func:`_pyluxcore`), which also keeps stdout clean.
- Log messages go to a Python handler that keeps the last lines (they are quoted in errors);
  the handler is unregistered at exit (``SetLogHandler(None)``): a handler left registered
  aborts the interpreter at shutdown.
- Halt conditions are only checked in ``UpdateStats()``: the backend polls it. The engine
  overshoots ``batch.haltspp``; the real sample count is read from the statistics.
- ``native.threads.count = 0`` means one thread: the key is always set explicitly.
- ``renderengine.seed`` is clamped to >= 1 and thread ``i`` uses ``seed + i``: run seed ``s``
  with ``T`` threads becomes ``1 + s * T`` so distinct seeds never share a random stream.
- ``GetOutputFloat(RGB)`` is linear radiance with rows bottom-up: flipped here. No pixel filter
  (``film.filter.type = NONE``), a ``NOP`` image pipeline.
- The perspective camera's field of view spans the *larger* image axis and its image is one
  pixel off vertically against Mitsuba's: the backend sets ``screenwindow`` explicitly so the
  model's fov (smaller axis) and framing are reproduced.
- Path depth: LuxCore's ``path.pathdepth.total = d`` equals Mitsuba's ``max_depth = d`` for
  d >= 2 (Mitsuba counts segments; LuxCore's depth 1 is also direct lighting, so
  ``max_depth = 1`` is refused).
- BIDIRCPU/BIDIRVMCPU are biased by their Russian roulette: it is switched off
  (``path.russianroulette.depth`` beyond the maximum depth).
- BIDIRVMCPU with the metropolis sampler is 24-40 % too bright: refused. BIDIRVMCPU leaves
  rows black at low spp unless the sampler's bucket size is 1.
- The metropolis sampler is mis-normalised below 4 spp, and keeps its large-step rate at 0.5
  during a built-in cooldown (at least about 1 M samples, often more): a burn-in (render,
  ``Pause``, ``Film.Clear``, ``Resume``), extended until a same-seed twin chain at rate 0.5 has
  diverged, makes the requested rate real. See :class:`LuxCoreBackend`.
"""

from __future__ import annotations

import atexit
import collections
import dataclasses
import glob
import importlib.machinery
import importlib.util
import os
import threading
import time
from typing import Any

import numpy as np

from lterror.errors import RenderError, StudyError
from lterror.render.base import Option, OptionError, RenderBackend, RenderResult, check_scene
from lterror.scenes.model import Material, Scene

ENGINES = {"path": "PATHCPU", "bdpt": "BIDIRCPU", "vcm": "BIDIRVMCPU", "lighttracer": "LIGHTCPU"}
INTEGRATORS = tuple(ENGINES)
SAMPLERS = ("random", "sobol", "metropolis")
#: below this budget LuxCore's metropolis sampler is mis-normalised (0.88 of the reference at 2 spp)
METROPOLIS_MIN_SPP = 4
#: LuxCore keeps the large-step rate at 0.5 for at least 500 k large steps (about 1 M samples)
METROPOLIS_COOLDOWN_SAMPLES = 1_000_000
#: LuxCore tests its luminance estimate every 250 k cooldown large steps, about 500 k samples
COOLDOWN_CHECK_STEP = 500_000
#: default (minimum) burn-in; with the cooldown check it grows by COOLDOWN_CHECK_STEP until the
#: cooldown is seen to be over. LuxCore's k-th test falls near k * 500 k samples (+- 1.4 k * sqrt(k):
#: large steps are a coin flip), so ours come 50 k samples after each of its tests
DEFAULT_BURNIN_SAMPLES = 1_050_000
#: the check gives up here (the cooldown's 1 % criterion can take long on heavy-tailed scenes)
DEFAULT_BURNIN_MAX_SAMPLES = 16_000_000
#: relative mean absolute difference of the two chains' films above which they have diverged:
#: while they are one chain the films differ by the pause overshoot only (1e-7 to 2e-5 measured),
#: 50 k samples after the cooldown's end by 7e-3 to 2e-2 (cornell, 32x32, at 1-1.5 M samples)
DIVERGED = 1e-3
#: LuxCore's renderengine.seed is an unsigned 32-bit integer clamped to >= 1
SEED_SPACE = 2**32 - 1
#: LuxCore's depth for max_depth = -1 (unlimited): long enough that nothing measurable is cut
UNLIMITED_DEPTH = 1024

#: every key of a luxcore [[algorithm]] table, declared once (LuxCoreBackend.options)
OPTIONS: tuple[Option, ...] = (
    Option("integrator", "choice", "path", "path (PATHCPU), bdpt (BIDIRCPU), vcm (BIDIRVMCPU: vertex connection "
           "and merging, biased but consistent), lighttracer (LIGHTCPU)", choices=INTEGRATORS),
    Option("sampler", "choice", "random", "random, sobol (low discrepancy) or metropolis (PSSMLT)", choices=SAMPLERS),
    Option("max_depth", "integer", None, "longest path, in Mitsuba's segments", minimum=2, also=(-1,),
           default_doc="the scene's"),
    Option("spp", "integer", None, "samples per pixel (or target_seconds)", minimum=1),
    Option("rr_depth", "integer", 3, "LuxCore's Russian-roulette start depth", minimum=1, applies="integrator = path"),
    # LuxCore's own defaults, except the burn-in, which is lterror's
    Option("large_step_rate", "number", 0.4, "PSSMLT's large-mutation probability", minimum=0, maximum=1,
           applies="sampler = metropolis"),
    Option("max_consecutive_reject", "integer", 512, "rejections before a forced accept", minimum=1,
           applies="sampler = metropolis"),
    Option("image_mutation_rate", "number", 0.1, "image-space mutation size", minimum=0, maximum=1,
           applies="sampler = metropolis"),
    Option("burnin_samples", "integer", DEFAULT_BURNIN_SAMPLES, "samples rendered and discarded before each run "
           f"(at least {METROPOLIS_COOLDOWN_SAMPLES:_} unless large_step_rate = 0.5)".replace("_", " "), minimum=0,
           hint="samples, not spp", applies="sampler = metropolis"),
    Option("burnin_in_seconds", "boolean", True, "whether a run's seconds include its burn-in",
           applies="sampler = metropolis"),
    Option("cooldown_check", "boolean", True, "extend the burn-in until a same-seed twin chain shows LuxCore's "
           "cooldown is over (needs threads = 1)", applies="sampler = metropolis"),
    Option("burnin_max_samples", "integer", DEFAULT_BURNIN_MAX_SAMPLES, "where the cooldown check gives up "
           "(>= burnin_samples)", minimum=0, applies="sampler = metropolis"),
    Option("start_radius", "number", 0.003, "bidirvm.startradius.scale", minimum=0, open=True,
           hint="a fraction of the scene's size", applies="integrator = vcm"),
    Option("alpha", "number", 0.95, "radius reduction per pass", minimum=0, maximum=1, open=True,
           applies="integrator = vcm"),
    Option("light_paths", "integer", 16384, "light paths per pass", minimum=1, applies="integrator = vcm"),
)
_BY_KEY = {o.key: o for o in OPTIONS}
METROPOLIS_KEYS = tuple(o.key for o in OPTIONS if o.applies == "sampler = metropolis")
VCM_KEYS = tuple(o.key for o in OPTIONS if o.applies == "integrator = vcm")
#: the defaults of the options that have one (integrator and sampler aside)
DEFAULTS: dict[str, Any] = {o.key: o.default for o in OPTIONS
                            if o.default is not None and o.key not in ("integrator", "sampler")}
#: samplers by kind (LuxCoreBackend.facts); vcm's vertex merging is biased but consistent
SAMPLER_KIND = {"random": "independent", "sobol": "qmc", "metropolis": "markov_chain"}
CONSISTENT_BIASED = {"path": False, "bdpt": False, "vcm": True, "lighttracer": False}


# ------------------------------------------------------------------------------------------
# importing pyluxcore quietly and safely

_LUX = None
_LOG: collections.deque[str] = collections.deque(maxlen=200)
_LOG_LOCK = threading.Lock()


def _log_handler(message: str) -> None:
    with _LOG_LOCK:
        _LOG.append(str(message).rstrip())


def _unregister_log_handler() -> None:
    if _LUX is not None:
        _LUX.SetLogHandler(None)


def _pyluxcore():
    """The ``pyluxcore`` extension module, loaded without the package's ``__init__``.

    The package's ``__init__`` prints to stdout and loads ``libtbbmalloc_proxy`` globally, after
    which importing Mitsuba in the same process aborts it; the extension itself finds its
    libraries through its RPATH. Initialised once with a log handler that keeps the recent log.

    Raises
    ------
    RenderError
        pyluxcore is not installed or cannot be loaded.
    """
    global _LUX
    if _LUX is not None:
        return _LUX
    spec = importlib.util.find_spec("pyluxcore")
    if spec is None or not spec.submodule_search_locations:
        raise RenderError("pyluxcore is not installed: pip install pyluxcore==2.11.2 --no-deps "
                          "(see docs/luxcore.md; scripts/setup.sh does this)")
    found = []
    for d in spec.submodule_search_locations:
        found += sorted(glob.glob(os.path.join(d, "pyluxcore*.so")) + glob.glob(os.path.join(d, "pyluxcore*.pyd")))
    if not found:
        raise RenderError(f"pyluxcore at {list(spec.submodule_search_locations)} has no extension module; "
                          "reinstall it: pip install --no-deps --force-reinstall pyluxcore==2.11.2")
    name = "pyluxcore.pyluxcore"
    try:
        loader = importlib.machinery.ExtensionFileLoader(name, found[0])
        mod = importlib.util.module_from_spec(importlib.util.spec_from_file_location(name, found[0], loader=loader))
        loader.exec_module(mod)
    except ImportError as exc:
        raise RenderError(f"cannot load pyluxcore from {found[0]}: {exc}; reinstall it: "
                          "pip install --no-deps --force-reinstall pyluxcore==2.11.2") from None
    mod.Init(_log_handler)
    _LUX = mod
    atexit.register(_unregister_log_handler)
    return mod


def _recent_log(n: int = 6) -> str:
    with _LOG_LOCK:
        lines = [line for line in _LOG if line][-n:]
    return " | ".join(lines)


# ------------------------------------------------------------------------------------------
# validation


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _check(key: str, value: Any, why: str = "") -> Any:
    return _BY_KEY[key].check(value, "luxcore", why)


def settings(algorithm: dict[str, Any]) -> dict[str, Any]:
    """The full, validated LuxCore settings of an ``[[algorithm]]`` table, defaults filled in.

    Only keys that apply to the chosen integrator and sampler appear; this dict is what every
    :class:`RenderResult` carries in ``extra`` (and the runner records in the manifest).
    Raises :class:`OptionError` naming the key.
    """
    integrator = _check("integrator", algorithm.get("integrator", "path"))
    sampler = _check("sampler", algorithm.get("sampler", "random"))
    if integrator == "vcm" and sampler == "metropolis":
        raise OptionError("integrator", "integrator = 'vcm' with sampler = 'metropolis' is refused for the luxcore "
                          "renderer: LuxCore's BIDIRVMCPU renders 24-40 % too bright with it; allowed samplers for "
                          "vcm: random, sobol")
    out: dict[str, Any] = {"engine": ENGINES[integrator], "integrator": integrator, "sampler": sampler}
    for key in METROPOLIS_KEYS:
        if key in algorithm and sampler != "metropolis":
            raise OptionError(key, f"{key} applies to sampler = 'metropolis' only (this algorithm has sampler = "
                                   f"{sampler!r}); remove it or use the metropolis sampler")
    for key in VCM_KEYS:
        if key in algorithm and integrator != "vcm":
            raise OptionError(key, f"{key} applies to integrator = 'vcm' only (this algorithm has integrator = "
                                   f"{integrator!r}); remove it or use vcm")
    if "rr_depth" in algorithm and integrator != "path":
        raise OptionError("rr_depth", f"rr_depth applies to integrator = 'path' only: for {integrator!r} LuxCore's "
                          "Russian roulette is biased, so lterror switches it off; remove rr_depth")

    depth = algorithm.get("max_depth")
    if depth is not None:
        _check("max_depth", depth, "LuxCore cannot render emitters-only paths: its depth 1 is direct lighting, "
               "like max_depth = 2")
    if depth == -1 and integrator != "path":
        raise OptionError("max_depth", f"max_depth = {depth!r} is not allowed for the luxcore renderer ({integrator} "
                          "runs without Russian roulette, so its paths need a finite depth); allowed values: an "
                          "integer >= 2")
    out["max_depth"] = depth
    spp = algorithm.get("spp")
    if spp is not None:
        _check("spp", spp)

    if integrator == "path":
        out["rr_depth"] = _check("rr_depth", algorithm.get("rr_depth", DEFAULTS["rr_depth"]))

    if sampler == "metropolis":
        if spp is not None and spp < METROPOLIS_MIN_SPP:
            raise OptionError("spp", f"spp = {spp!r} is not allowed for the luxcore renderer (LuxCore's metropolis "
                              f"sampler is mis-normalised below {METROPOLIS_MIN_SPP} spp: 0.88 of the reference at "
                              f"2 spp); allowed values: an integer >= {METROPOLIS_MIN_SPP}")
        p = {k: algorithm.get(k, DEFAULTS[k]) for k in METROPOLIS_KEYS}
        for key in ("large_step_rate", "max_consecutive_reject", "image_mutation_rate", "burnin_samples",
                    "burnin_in_seconds"):
            _check(key, p[key])
        if p["burnin_samples"] < METROPOLIS_COOLDOWN_SAMPLES and p["large_step_rate"] != 0.5:
            raise OptionError("burnin_samples", f"burnin_samples = {p['burnin_samples']!r} is not allowed for the "
                              f"luxcore renderer (large_step_rate = {p['large_step_rate']} cannot take effect: "
                              "LuxCore's metropolis sampler uses 0.5 during a cooldown of about 1 M samples "
                              "whatever was asked; only large_step_rate = 0.5 may run without a burn-in); allowed "
                              f"values: an integer >= {METROPOLIS_COOLDOWN_SAMPLES}")
        _check("cooldown_check", p["cooldown_check"])
        _check("burnin_max_samples", p["burnin_max_samples"])
        if p["burnin_max_samples"] < p["burnin_samples"]:
            raise OptionError("burnin_max_samples", f"burnin_max_samples = {p['burnin_max_samples']!r} is not "
                              "allowed for the luxcore renderer; allowed values: an integer >= burnin_samples "
                              f"({p['burnin_samples']})")
        if p["large_step_rate"] == 0.5 or p["burnin_samples"] == 0:
            # 0.5 is the cooldown's own rate: a twin at 0.5 never diverges, nothing to check
            p["cooldown_check"] = False
        out.update(p)

    if integrator == "vcm":
        p = {k: algorithm.get(k, DEFAULTS[k]) for k in VCM_KEYS}
        for key in VCM_KEYS:
            _check(key, p[key])
        out.update(p)
    return out


# ------------------------------------------------------------------------------------------
# neutral scene -> LuxCore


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
    """
    p = f"scene.materials.{name}."
    k = material.kind
    props: dict[str, Any] = {}
    if k == "diffuse":
        props.update({p + "type": "matte", p + "kd": _triple(material.reflectance)})
    elif k == "dielectric":
        props.update({p + "type": "glass", p + "kr": "1 1 1", p + "kt": "1 1 1",
                      p + "interiorior": float(material.ior), p + "exteriorior": 1.0})
    elif k == "rough_dielectric":
        props.update({p + "type": "roughglass", p + "kr": "1 1 1", p + "kt": "1 1 1",
                      p + "interiorior": float(material.ior), p + "exteriorior": 1.0,
                      p + "uroughness": float(material.alpha), p + "vroughness": float(material.alpha)})
    elif k == "conductor":
        props.update({p + "type": "mirror", p + "kr": _triple(material.reflectance)})
    elif k == "rough_conductor":
        tex = f"scene.textures.{name}__fresnel."
        props.update({tex + "type": "fresnelcolor", tex + "kr": _triple(material.reflectance),
                      p + "type": "metal2", p + "fresnel": f"{name}__fresnel",
                      p + "uroughness": float(material.alpha), p + "vroughness": float(material.alpha)})
    else:
        raise RenderError(f"material kind {k!r} has no LuxCore translation")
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


def _luxcore_depth(max_depth: int | None, scene_depth: int) -> int:
    d = scene_depth if max_depth is None else max_depth
    return UNLIMITED_DEPTH if d == -1 else int(d)


def _check_threads(s: dict[str, Any], threads: int) -> None:
    if threads > 1 and s.get("cooldown_check"):
        raise OptionError(None, f"threads = {threads} with the metropolis cooldown check: the check compares the run's "
                         "chain with a same-seed twin, which only reproduces with one thread per run; set "
                         "threads = 1 (workers fill the cores) or cooldown_check = false")


def map_seed(seed: int, threads: int) -> int:
    """LuxCore's ``renderengine.seed`` for run seed ``seed``: ``1 + seed * threads``.

    LuxCore clamps the seed to >= 1 and seeds thread ``i`` with ``seed + i``, so this keeps the
    random streams of distinct run seeds disjoint.

    Raises
    ------
    RenderError
        The mapped seed does not fit LuxCore's unsigned 32-bit seed.
    """
    if not (_is_int(seed) and seed >= 0):
        raise RenderError(f"seed = {seed!r}: need an integer >= 0")
    mapped = 1 + seed * threads
    if mapped + threads - 1 > SEED_SPACE:
        raise RenderError(f"seed = {seed} with {threads} threads does not fit LuxCore's 32-bit seed; use seeds "
                          f"below {(SEED_SPACE - threads + 1) // threads}")
    return mapped


def film_rgb(lux, session) -> np.ndarray:
    """A session's RGB film as float32 linear radiance, in LuxCore's (bottom-up) row order."""
    film = session.GetFilm()
    raw = np.zeros((film.GetHeight(), film.GetWidth(), 3), dtype=np.float32)
    film.GetOutputFloat(lux.FilmOutputType.RGB, raw)
    return raw


def chain_divergence(lux, a, b) -> float:
    """Relative mean absolute difference of two paused sessions' RGB films.

    Used by the cooldown check: two single-thread sessions with the same seed, one at the
    requested large-step rate and one at LuxCore's cooldown rate 0.5, run the same chain (same
    random numbers, same decisions) until the cooldown ends, and different chains after it.
    """
    x, y = (film_rgb(lux, session).astype(np.float64) for session in (a, b))
    scale = 0.5 * (np.abs(x).mean() + np.abs(y).mean())
    return float(np.abs(x - y).mean() / scale) if scale > 0 else 0.0


@dataclasses.dataclass
class _CooldownCheck:
    divergence: list[float] = dataclasses.field(default_factory=list)
    burnin_seconds: float = 0.0  # the run's session, extended past the first burn-in target
    wall: float = 0.0  # the twin's
    cpu: float = 0.0


# ------------------------------------------------------------------------------------------
# the backend


class LuxCoreBackend(RenderBackend):
    """LuxCoreRender in the worker's own process (one render session per run).

    Algorithm keys: ``integrator`` = ``path`` (PATHCPU, default), ``bdpt`` (BIDIRCPU), ``vcm``
    (BIDIRVMCPU: vertex connection and merging, biased but consistent) or ``lighttracer``
    (LIGHTCPU); ``sampler`` = ``random`` (default), ``sobol`` or ``metropolis``; ``max_depth``
    (Mitsuba's segment count, >= 2; default: the scene's); ``spp``.

    Options: ``rr_depth`` (path only; LuxCore's Russian-roulette start depth, default 3).
    Metropolis: ``large_step_rate`` (PSSMLT's large-mutation probability, default 0.4),
    ``max_consecutive_reject`` (512), ``image_mutation_rate`` (0.1), ``burnin_samples`` (the minimum
    number of samples rendered and discarded before each run so that LuxCore's cooldown is over and
    the requested rate is real, default 1 050 000, 50 000 after LuxCore's own test near 1 M; at
    least 1 000 000 unless the rate is 0.5), ``cooldown_check`` (default true: the burn-in goes on,
    500 000 samples at a time, until the cooldown is seen to be over, see below),
    ``burnin_max_samples`` (where the check gives up with an error, default 16 000 000) and
    ``burnin_in_seconds`` (whether the run's ``seconds`` include the burn-in, default true: it is
    part of the algorithm's cost).

    The cooldown check: LuxCore's sampler uses the large-step rate 0.5 until its estimate of the
    image's mean luminance changes by less than 1 % between two tests 250 k large steps apart, which
    on a scene with heavy-tailed paths can take several million samples. Its state is not visible
    from Python, so the backend renders a twin: the same seed at rate 0.5, paused at the same sample
    count. With one thread both sessions draw the same random numbers and make the same decisions as
    long as both use 0.5, so their films agree to the pause overshoot (relative difference 1e-7 to
    2e-5 measured); once the cooldown is over they are different chains (7e-3 to 2e-2 only 50 k
    samples later). The burn-in ends at the first test where the films differ by more than
    :data:`DIVERGED`; a divergence too recent to show is caught one test later. The twin's time is
    not part of the run's ``seconds``; it is recorded as ``cooldown_check_seconds``, with the number
    of tests as ``cooldown_checks`` and the films' difference at each test as
    ``cooldown_divergence``.

    VCM: ``start_radius`` (LuxCore's ``bidirvm.startradius.scale``, a fraction of the scene's size,
    default 0.003), ``alpha`` (radius reduction per pass, default 0.95) and ``light_paths`` (light
    paths per pass, default 16384).

    Depth: for ``path`` LuxCore's depth equals Mitsuba's ``max_depth``. For ``bdpt`` and ``vcm``
    ``max_depth`` limits both the eye and the light sub-path; LuxCore's bidirectional MIS weights
    do not account for the limits, so these agree with a depth-``max_depth`` path tracer only
    where paths longer than ``max_depth`` carry little energy (docs/luxcore.md). ``lighttracer``
    gets ``light.maxdepth = max_depth - 1`` and does not render emitters seen directly.
    """

    name = "luxcore"
    options = OPTIONS
    #: every run is a new render session: an untimed repeat per budget would warm nothing (and
    #: for metropolis would redo the burn-in and its cooldown check)
    warm_per_budget = False

    def __init__(self) -> None:
        self._scene = None
        self._settings: dict[str, Any] = {}
        self._facts: dict[str, Any] = {}
        self._threads = 1
        self._resolution = (0, 0)
        self._scene_name = ""
        self._depth = 0

    @classmethod
    def validate(cls, algorithm: dict[str, Any], *, threads: int = 1) -> None:
        _check_threads(settings(algorithm), threads)

    @classmethod
    def facts(cls, algorithm: dict[str, Any]) -> dict[str, Any]:
        integrator, sampler = cls.value(algorithm, "integrator"), cls.value(algorithm, "sampler")
        return {"integrator": integrator, "sampler": sampler, "sampler_kind": SAMPLER_KIND.get(sampler),
                "consistent_biased": CONSISTENT_BIASED.get(integrator)}

    @classmethod
    def check_available(cls) -> None:
        _pyluxcore()  # loading the extension takes about 30 ms

    @classmethod
    def version(cls) -> str:
        return f"luxcore {_pyluxcore().Version()}"

    def prepare(self, scene: Any, algorithm: dict[str, Any], *, resolution: tuple[int, int],
                threads: int) -> None:
        self._settings = settings(algorithm)
        self._facts = self.facts(algorithm)
        if not (_is_int(threads) and threads >= 1):
            raise RenderError(f"threads = {threads!r}: need a positive integer (LuxCore reads 0 as one thread)")
        if not isinstance(scene, Scene):
            raise RenderError(f"scene {scene!r}: the luxcore renderer takes built-in scenes only "
                              "(scene files: use renderer = 'command' with luxcoreconsole)")
        lux = _pyluxcore()
        _check_threads(self._settings, threads)
        self._resolution = (int(resolution[0]), int(resolution[1]))
        self._threads = threads
        self._scene_name = scene.name
        self._depth = _luxcore_depth(self._settings["max_depth"], scene.max_depth)
        if self._depth < 2:
            raise StudyError(f"scene {scene.name!r} has max_depth = {scene.max_depth}; the luxcore renderer "
                             "needs max_depth >= 2 (set max_depth in the [[algorithm]] table)")
        try:
            self._scene = build_scene(lux, scene, self._resolution)
        except RuntimeError as exc:
            raise RenderError(f"LuxCore could not build scene {scene.name!r}: {exc} ({_recent_log()})") from None
        self._settings["max_depth"] = -1 if self._depth == UNLIMITED_DEPTH else self._depth

    # -- configuration ------------------------------------------------------------------

    def config(self, *, seed: int, halt_spp: int, large_step_rate: float | None = None) -> dict[str, Any]:
        """The render configuration properties for one run (everything but the scene);
        ``large_step_rate`` overrides the algorithm's (the cooldown check's twin chain)."""
        s = self._settings
        w, h = self._resolution
        d = self._depth
        cfg: dict[str, Any] = {
            "renderengine.type": s["engine"],
            "renderengine.seed": map_seed(seed, self._threads),
            "native.threads.count": self._threads,
            "film.width": w, "film.height": h,
            "film.filter.type": "NONE",
            "film.imagepipelines.0.0.type": "NOP",
            "batch.haltspp": int(halt_spp), "batch.halttime": 0,
            "film.noiseestimation.warmup": 2**30,  # no adaptive noise estimation work
            "lightstrategy.type": "LOG_POWER",
        }
        if s["engine"] == "PATHCPU":
            cfg.update({"path.pathdepth.total": d, "path.pathdepth.diffuse": d, "path.pathdepth.glossy": d,
                        "path.pathdepth.specular": d, "path.russianroulette.depth": s["rr_depth"],
                        "path.hybridbackforward.enable": 0})
        elif s["engine"] == "LIGHTCPU":
            cfg.update({"light.maxdepth": d - 1, "path.maxdepth": d - 1, "path.russianroulette.depth": d + 1})
        else:
            cfg.update({"path.maxdepth": d, "light.maxdepth": d, "path.russianroulette.depth": d + 1})
        smp = s["sampler"]
        cfg["sampler.type"] = smp.upper()
        if smp == "metropolis":
            rate = s["large_step_rate"] if large_step_rate is None else large_step_rate
            cfg.update({"sampler.metropolis.largesteprate": float(rate),
                        "sampler.metropolis.maxconsecutivereject": int(s["max_consecutive_reject"]),
                        "sampler.metropolis.imagemutationrate": float(s["image_mutation_rate"])})
        elif s["engine"] == "BIDIRVMCPU":
            # larger buckets leave whole rows black at 2-4 spp
            cfg[f"sampler.{smp}.bucketsize"] = 1
        if s["engine"] == "BIDIRVMCPU":
            cfg.update({"bidirvm.lightpath.count": int(s["light_paths"]),
                        "bidirvm.startradius.scale": float(s["start_radius"]),
                        "bidirvm.alpha": float(s["alpha"])})
        return cfg

    # -- rendering ----------------------------------------------------------------------

    def warmup(self) -> None:
        """An untimed tiny render (thread pools, first-use allocations); no burn-in."""
        self._render(seed=0, spp=self._min_spp(), burnin=0)

    def _min_spp(self) -> int:
        return METROPOLIS_MIN_SPP if self._settings.get("sampler") == "metropolis" else 1

    def render(self, *, seed: int, spp: int) -> RenderResult:
        """Render one run. A metropolis budget below 4 spp (calibration probes) is raised to 4
        and the real spp is reported."""
        if self._scene is None:
            raise RenderError("LuxCoreBackend.render() called before prepare()")
        if not (_is_int(spp) and spp >= 1):
            raise RenderError(f"spp = {spp!r}: need a positive integer")
        # burnin_samples is a metropolis setting only
        return self._render(seed=seed, spp=max(spp, self._min_spp()), burnin=self._settings.get("burnin_samples", 0))

    def _session(self, lux, cfg: dict[str, Any]):
        try:
            return lux.RenderSession(lux.RenderConfig(_to_properties(lux, cfg), self._scene))
        except RuntimeError as exc:
            raise RenderError(f"LuxCore rejected the configuration ({exc}); log: {_recent_log()}") from None

    def _render(self, *, seed: int, spp: int, burnin: int) -> RenderResult:
        lux = _pyluxcore()
        w, h = self._resolution
        pixels = w * h
        s = self._settings
        cfg = self.config(seed=seed, halt_spp=0 if burnin else spp)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        session = self._session(lux, cfg)
        burnin_seconds = burnin_spp = 0.0
        check = None
        try:
            session.Start()
            start = time.perf_counter()
            setup_seconds = start - wall0
            if burnin:
                t = time.perf_counter()
                self._poll(session, target=burnin)
                session.Pause()
                burnin_seconds = time.perf_counter() - t
                if s.get("cooldown_check"):
                    check = self._cooldown_check(lux, session, seed=seed, target=burnin)
                    burnin_seconds += check.burnin_seconds
                burnin_spp = self._samples(session) / pixels
                session.GetFilm().Clear()
                session.Resume()
            t = time.perf_counter()
            self._poll(session, target=spp * pixels)
            wall = time.perf_counter()
            render_seconds = wall - t
            samples = self._samples(session)
            engine_seconds = float(session.GetStats().Get("stats.renderengine.time").GetFloat())
            raw = film_rgb(lux, session)
        except RuntimeError as exc:
            raise RenderError(f"LuxCore render failed (seed {seed}, spp {spp}): {exc}; log: {_recent_log()}") from None
        finally:
            try:
                session.Stop()
            except RuntimeError:
                pass
        # the twin chain is a measurement, not part of the algorithm: its time is kept aside
        aside_wall, aside_cpu = (check.wall, check.cpu) if check else (0.0, 0.0)
        cpu = time.process_time() - cpu0 - aside_cpu
        seconds = wall - wall0 - aside_wall
        if not s.get("burnin_in_seconds", True):
            seconds -= burnin_seconds
        real_spp = samples / pixels
        image = np.ascontiguousarray(raw[::-1])  # LuxCore's rows are bottom-up
        extra = {**s, **self._facts}
        extra.update({"renderer_seed": map_seed(seed, self._threads), "spp_requested": int(spp),
                      "spp_exact": real_spp, "setup_seconds": setup_seconds, "render_seconds": render_seconds,
                      "engine_seconds": engine_seconds})
        if s["sampler"] == "metropolis":
            extra.update({"burnin_spp": burnin_spp, "burnin_seconds": burnin_seconds})
        if check:
            # the films' difference at each test: ~1e-5 while one chain, then the jump
            extra.update({"cooldown_checks": len(check.divergence), "cooldown_divergence": check.divergence,
                          "cooldown_check_seconds": check.wall})
        return RenderResult(image=image, seconds=seconds, cpu_seconds=cpu, threads=self._threads,
                            spp=max(1, int(round(real_spp))), extra=extra)

    def _cooldown_check(self, lux, session, *, seed: int, target: int) -> _CooldownCheck:
        """Extend the paused ``session``'s burn-in until a same-seed twin at rate 0.5 diverges.

        Leaves ``session`` paused past the cooldown. Returns the films' difference at each test,
        the session's extra burn-in time, and the wall and CPU time spent on the twin.
        """
        s = self._settings
        out = _CooldownCheck()
        t, c = time.perf_counter(), time.process_time()
        twin = self._session(lux, self.config(seed=seed, halt_spp=0, large_step_rate=0.5))
        out.wall, out.cpu = time.perf_counter() - t, time.process_time() - c
        try:
            while True:
                t, c = time.perf_counter(), time.process_time()
                if out.divergence:
                    twin.Resume()
                else:
                    twin.Start()
                self._poll(twin, target=self._samples(session))
                twin.Pause()
                out.divergence.append(chain_divergence(lux, session, twin))
                out.wall += time.perf_counter() - t
                out.cpu += time.process_time() - c
                if out.divergence[-1] > DIVERGED:
                    return out
                if target >= s["burnin_max_samples"]:
                    raise RenderError(
                        f"LuxCore's metropolis cooldown was not over after {self._samples(session):.0f} "
                        f"burn-in samples (seed {seed}, scene {self._scene_name!r}): large_step_rate = "
                        f"{s['large_step_rate']} would not take effect. Raise burnin_max_samples (LuxCore "
                        "ends the cooldown once its luminance estimate changes by < 1 % between checks, "
                        "which takes long on heavy-tailed scenes), or set cooldown_check = false to run "
                        "unverified with burnin_samples")
                target = min(target + COOLDOWN_CHECK_STEP, s["burnin_max_samples"])
                t = time.perf_counter()
                session.Resume()
                self._poll(session, target=target)
                session.Pause()
                out.burnin_seconds += time.perf_counter() - t
        finally:
            t, c = time.perf_counter(), time.process_time()
            try:
                twin.Stop()
            except RuntimeError:
                pass
            out.wall += time.perf_counter() - t
            out.cpu += time.process_time() - c

    @staticmethod
    def _samples(session) -> float:
        return float(session.GetStats().Get("stats.renderengine.total.samplecount").GetFloat())

    def _poll(self, session, *, target: float) -> None:
        """Wait until the session has rendered ``target`` samples (or has halted).

        LuxCore only checks ``batch.haltspp`` inside ``UpdateStats()``, so this polls it, sleeping
        0.3x the predicted remaining time (from the measured sample rate) so that the overshoot
        stays a small fraction of the budget; the caller records the real sample count.
        """
        sleep = 1e-4
        while True:
            session.UpdateStats()
            stats = session.GetStats()
            done = float(stats.Get("stats.renderengine.total.samplecount").GetFloat())
            if done >= target or session.HasDone():
                return
            rate = float(stats.Get("stats.renderengine.total.samplesec").GetFloat())
            if rate > 0:
                sleep = (target - done) / rate * 0.3
            time.sleep(min(max(sleep, 5e-5), 0.002))

    def close(self) -> None:
        self._scene = None
