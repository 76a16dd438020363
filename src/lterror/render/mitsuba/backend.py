"""The Mitsuba 3 backend: a built-in scene or a Mitsuba XML file, loaded once, rendered per seed."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

import numpy as np

from lterror.errors import RenderError
from lterror.render.base import RenderBackend, RenderResult, check_render_request
from lterror.render.mitsuba.options import OPTIONS, facts
from lterror.render.mitsuba.translate import mitsuba_dict
from lterror.render.mitsuba.variants import _mitsuba, select_variant
from lterror.render.mitsuba.xmlfile import _xml_with_settings
from lterror.scenes.model import Scene

SEED_LIMIT = 2**32  # Mitsuba's samplers take a 32-bit seed


@contextlib.contextmanager
def scene_folder(mi, folder: Path):
    """Resolve a scene file's relative paths (meshes, textures) against its folder while it loads.

    Mitsuba's file resolver is process-global: a folder left in it would resolve the next scene's
    files (another study's, in a long-lived worker), so its list is restored afterwards. Everything
    a scene refers to is read when it loads.
    """
    resolver = mi.file_resolver()
    before = [str(resolver[i]) for i in range(len(resolver))]
    resolver.prepend(str(folder))
    try:
        yield
    finally:
        resolver.clear()
        for p in before:
            resolver.append(p)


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
    options = OPTIONS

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
        return facts(algorithm)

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
                with scene_folder(mi, path.resolve().parent):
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
        check_render_request(seed, spp, seed_limit=SEED_LIMIT, renderer="Mitsuba")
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
