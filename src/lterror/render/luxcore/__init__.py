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

Modules: :mod:`.loader` (pyluxcore and its log), :mod:`.settings` (the declared keys, their checks,
the facts, depth and seed), :mod:`.scene` (neutral scene -> LuxCore), :mod:`.cooldown` (films and
their divergence), :mod:`.backend` (:class:`LuxCoreBackend`: sessions, burn-in, cooldown check).
"""

from lterror.render.luxcore.backend import LuxCoreBackend
from lterror.render.luxcore.cooldown import chain_divergence, film_rgb
from lterror.render.luxcore.loader import recent_log
from lterror.render.luxcore.scene import build_scene, camera_props, material_props
from lterror.render.luxcore.settings import (COOLDOWN_CHECK_STEP, DEFAULT_BURNIN_MAX_SAMPLES, DEFAULT_BURNIN_SAMPLES,
                                             DEFAULTS, DIVERGED, ENGINES, INTEGRATORS, METROPOLIS_COOLDOWN_SAMPLES,
                                             METROPOLIS_KEYS, METROPOLIS_MIN_SPP, OPTIONS, SAMPLERS, SEED_SPACE,
                                             UNLIMITED_DEPTH, VCM_KEYS, map_seed, settings)

__all__ = ["COOLDOWN_CHECK_STEP", "DEFAULTS", "DEFAULT_BURNIN_MAX_SAMPLES", "DEFAULT_BURNIN_SAMPLES", "DIVERGED",
           "ENGINES", "INTEGRATORS", "LuxCoreBackend", "METROPOLIS_COOLDOWN_SAMPLES", "METROPOLIS_KEYS",
           "METROPOLIS_MIN_SPP", "OPTIONS", "SAMPLERS", "SEED_SPACE", "UNLIMITED_DEPTH", "VCM_KEYS", "build_scene",
           "camera_props", "chain_divergence", "film_rgb", "map_seed", "material_props", "recent_log", "settings"]
