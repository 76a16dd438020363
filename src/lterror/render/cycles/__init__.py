"""Blender Cycles backend (``bpy`` 4.5 from PyPI): unbiased path tracing with blue-noise or Sobol
patterns, path guiding (Open PGL), the light tree and OpenImageDenoise, on the CPU.

Facts about bpy 4.5.17 this package handles (measured; docs/cycles.md):

- Defaults that bias or change the budget are reset (:mod:`.control`): engine CYCLES (the
  factory default is EEVEE), adaptive sampling and denoising off, no sample clamping, Filter
  Glossy 0, dither 0, Standard view transform, a one-pixel box filter, every per-kind bounce
  limit equal to the total.
- Sample 0 ignores the seed (every seed's first sample hits the pixel centre): a run of ``spp``
  samples renders samples ``1..spp`` of ``spp + 1`` (:func:`.options.sample_window`).
- Depth: Cycles' bounces = Mitsuba's ``max_depth - 2`` (agreement at depths 2 and 3).
- Read-out: a 32-bit EXR written to a RAM folder, read with OpenEXR (:mod:`.readout`).
- ``bpy`` is imported only in workers (:mod:`.loader`); it hangs in ``render`` after a ``fork``
  (workers are spawned), prints to file descriptor 1 (silenced around each render) and needs
  numpy < 2 (its own environment, ``.venv-cycles``).

Modules: :mod:`.options` (the declared keys, facts, depth and sample window), :mod:`.scene`
(neutral scene -> ``bpy.data``), :mod:`.control` (render settings), :mod:`.readout`,
:mod:`.loader`, :mod:`.backend` (:class:`CyclesBackend`). None imports bpy at import time.
"""

from lterror.render.cycles.backend import SEED_LIMIT, CyclesBackend
from lterror.render.cycles.options import DENOISERS, OPTIONS, SAMPLERS, bounces, facts, sample_window, settings

__all__ = ["CyclesBackend", "DENOISERS", "OPTIONS", "SAMPLERS", "SEED_LIMIT", "bounces", "facts", "sample_window",
           "settings"]
