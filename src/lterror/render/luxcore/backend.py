"""The LuxCore backend: one render session per run, polled to its budget, with the metropolis
burn-in and its cooldown check."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from lterror.errors import RenderError, StudyError
from lterror.render.base import RenderBackend, RenderResult
from lterror.render.luxcore.cooldown import _CooldownCheck, chain_divergence, film_rgb
from lterror.render.luxcore.loader import _pyluxcore, log_mark, recent_log
from lterror.render.luxcore.scene import _to_properties, build_scene
from lterror.render.luxcore.settings import (CONSISTENT_BIASED, COOLDOWN_CHECK_STEP, DIVERGED, METROPOLIS_MIN_SPP,
                                             OPTIONS, SAMPLER_KIND, UNLIMITED_DEPTH, _check_threads, _is_int,
                                             _luxcore_depth, map_seed, settings)
from lterror.scenes.model import Scene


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
        self._log_since = 0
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
        self._log_since = log_mark()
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
            raise RenderError(f"LuxCore could not build scene {scene.name!r}: {exc} ({recent_log(self._log_since)})") from None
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
            raise RenderError(f"LuxCore rejected the configuration ({exc}); log: {recent_log(self._log_since)}") from None

    def _render(self, *, seed: int, spp: int, burnin: int) -> RenderResult:
        lux = _pyluxcore()
        self._log_since = log_mark()  # a failure quotes this session's log only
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
            raise RenderError(f"LuxCore render failed (seed {seed}, spp {spp}): {exc}; log: {recent_log(self._log_since)}") from None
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
