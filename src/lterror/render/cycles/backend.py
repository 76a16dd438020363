"""The Cycles backend: Blender's scene built once per worker (or a ``.blend`` file opened), one
``render`` call per run, read back from a RAM folder."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from lterror.errors import RenderError, StudyError
from lterror.render.base import RenderBackend, RenderResult, check_render_request
from lterror.render.cycles.control import configure, set_run
from lterror.render.cycles.loader import _bpy, check_installed, silenced_stdout, version
from lterror.render.cycles.options import OPTIONS, facts, settings
from lterror.render.cycles.readout import ram_folder, read_render, remove_folder
from lterror.render.cycles.scene import build_scene
from lterror.scenes.model import Scene

#: Cycles' seed is a signed 32-bit integer property
SEED_LIMIT = 2**31
#: the backend whose scene Blender holds: Blender's data is one per process, and a worker may
#: keep two backends (two algorithms) loaded and alternate between them
_LOADED: "CyclesBackend | None" = None


class CyclesBackend(RenderBackend):
    """Blender Cycles (``bpy`` 4.5) in the worker's own process, on the CPU.

    Algorithm keys: ``integrator`` = ``path``; ``sampler`` = ``blue_noise`` (default) or
    ``sobol``; ``max_depth`` (Mitsuba's segments, >= 2; Cycles gets ``max_depth - 2`` bounces for
    every kind); ``spp``; and ``guiding``, ``guiding_training_samples``, ``light_tree``,
    ``denoise`` (``none``, ``oidn``), ``caustics_reflective``, ``caustics_refractive``,
    ``blur_glossy``, ``persistent_data`` (docs/cycles.md has the table).

    A run renders samples ``1..spp`` of ``spp + 1`` (Cycles' sample 0 ignores the seed). Its runs
    want 2 threads (:attr:`preferred_threads`): a one-thread Cycles render keeps two OS threads
    busy, so two one-thread workers on two cores run at half speed each.

    Scenes: built-in scenes (:mod:`.scene`), or a ``.blend`` file, whose camera, objects and
    materials are used as they are; only the render settings are lterror's.

    Blender holds one scene per process: when another backend in the same worker has loaded its
    own since, :meth:`render` loads this one again and renders once untimed before the run.
    """

    name = "cycles"
    options = OPTIONS
    preferred_threads = 2
    #: no kernel is compiled per budget; the warm-up builds the scene (BVH) once
    warm_per_budget = False

    def __init__(self) -> None:
        self._source: tuple | None = None
        self._folder: Path | None = None
        self._threads = 1
        self._info: dict[str, Any] = {}

    @classmethod
    def validate(cls, algorithm: dict[str, Any], *, threads: int = 1) -> None:
        settings(algorithm)

    @classmethod
    def facts(cls, algorithm: dict[str, Any]) -> dict[str, Any]:
        return facts(algorithm)

    @classmethod
    def check_available(cls) -> None:
        check_installed()

    @classmethod
    def version(cls) -> str:
        return version()

    def prepare(self, scene: Any, algorithm: dict[str, Any], *, resolution: tuple[int, int] | None,
                threads: int) -> None:
        s = settings(algorithm)
        if not (isinstance(threads, int) and not isinstance(threads, bool) and threads >= 1):
            raise RenderError(f"threads = {threads!r}: need a positive integer")
        if not isinstance(scene, (Scene, str, Path)):
            raise RenderError(f"scene of type {type(scene).__name__}: give a built-in Scene or the path "
                              "of a .blend file")
        self._source = (scene, algorithm, s, resolution, threads)
        self._threads = threads
        self._load()

    def _load(self) -> None:
        """Put this backend's scene and settings into Blender (whose data is one per process)."""
        global _LOADED
        scene, algorithm, s, resolution, threads = self._source
        bpy = _bpy()
        _LOADED = None
        with silenced_stdout():
            if isinstance(scene, Scene):
                bpy.ops.wm.read_factory_settings(use_empty=True)
                size = tuple(resolution or scene.resolution)
                build_scene(bpy, scene, size)
                depth = scene.max_depth if s["max_depth"] is None else s["max_depth"]
            else:
                depth = self._open(bpy, Path(scene), s["max_depth"])
                size = resolution
            if depth != -1 and depth < 2:
                raise StudyError(f"scene {getattr(scene, 'name', scene)!r} has max_depth = {depth}; the cycles "
                                 "renderer needs max_depth >= 2 (set max_depth in the [[algorithm]] table)")
            set_info = configure(bpy, s, max_depth=depth, threads=threads, resolution=size)
        if self._folder is None:
            self._folder = ram_folder()
        r = bpy.context.scene.render
        r.filepath = str(self._folder / "run.exr")
        _LOADED = self
        self._info = {**self.facts(algorithm), **{k: v for k, v in s.items() if k not in ("integrator", "sampler")},
                      "max_depth": depth, **set_info, "width": int(r.resolution_x), "height": int(r.resolution_y)}

    @staticmethod
    def _open(bpy, path: Path, max_depth: int | None) -> int:
        """Open a ``.blend`` file; its depth (``max_bounces + 2``) unless the algorithm sets one."""
        if path.suffix.lower() != ".blend":
            raise RenderError(f"{path}: the cycles renderer reads .blend files (give [[scene]] file = \"x.blend\")")
        if not path.is_file():
            raise RenderError(f"{path}: no such .blend file")
        try:
            bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
        except RuntimeError as exc:
            raise RenderError(f"{path}: Blender cannot open it ({str(exc).strip()})") from None
        sc = bpy.context.scene
        if sc.camera is None:
            raise RenderError(f"{path}: its scene {sc.name!r} has no active camera; set one in Blender "
                              "(Scene properties > Camera) and save the file")
        return sc.cycles.max_bounces + 2 if max_depth is None else max_depth

    def warmup(self) -> None:
        """One untimed render: builds Cycles' scene (kept by persistent data) and its thread pool."""
        self.render(seed=0, spp=1)

    def render(self, *, seed: int, spp: int) -> RenderResult:
        if self._source is None:
            raise RenderError("CyclesBackend.render() called before prepare()")
        check_render_request(seed, spp, seed_limit=SEED_LIMIT, renderer="Cycles")
        bpy = _bpy()
        if _LOADED is not self:  # another backend of this worker loaded its scene since
            self._load()
            self._render(bpy, seed=0, spp=1)  # untimed, as the warm-up: Cycles' scene is built anew
        return self._render(bpy, seed=seed, spp=spp)

    def _render(self, bpy, *, seed: int, spp: int) -> RenderResult:
        set_run(bpy, seed=seed, spp=spp)
        out = Path(bpy.context.scene.render.filepath)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        with silenced_stdout():
            try:
                bpy.ops.render.render(write_still=True)
            except RuntimeError as exc:
                raise RenderError(f"Cycles render failed (seed {seed}, spp {spp}): {str(exc).strip()}") from None
        seconds = time.perf_counter() - wall0  # the render and Blender's write into RAM, not our read
        cpu = time.process_time() - cpu0
        image = read_render(out)
        return RenderResult(image=image, seconds=seconds, cpu_seconds=cpu, threads=self._threads, spp=spp,
                            extra=dict(self._info))

    def close(self) -> None:
        global _LOADED
        remove_folder(self._folder)
        self._folder = None
        self._source = None
        if _LOADED is self:
            _LOADED = None

    def abort(self) -> None:
        remove_folder(self._folder)
