"""``generate``: render a study's N short runs per (scene, algorithm), resumably.

Layout of the study directory ``DIR``::

    DIR/manifest.sqlite                               see lterror.manifest
    DIR/runs/<scene>/<algorithm>/<idx:05d>_seed<seed>.exr
    DIR/references/<scene>/<idx:05d>_seed<seed>.exr     the runs of a reference lterror renders
    DIR/references/<scene>.{exr,variance.npy,variance-Y.npy,json}  that reference: mean, variance, record

The package's modules, one concept each:

- :mod:`lterror.runner.generation`: :func:`generate` (scheduling, the manifest, resume);
- :mod:`lterror.runner.seeds`: every run's seed (:func:`derive_seed`, :func:`run_seed`,
  :func:`reference_seed`);
- :mod:`lterror.runner.checks`: nothing lost, nothing doubled (the lock, links, a done run's file);
- :mod:`lterror.runner.references`: the references lterror renders (``[[scene]] reference = {...}``);
- :mod:`lterror.runner.calibration`: the budget calibration (``target_seconds``);
- :mod:`lterror.runner.summary`: what ``generate`` did (:class:`GenerateSummary`).
"""

from lterror.runner.calibration import calibrate
from lterror.runner.checks import LOCK_NAME
from lterror.runner.generation import generate
from lterror.runner.references import REFERENCE_FORMAT, REFERENCE_FORMAT_VERSION, REFERENCES_FOLDER
from lterror.runner.seeds import derive_seed, reference_seed, run_filename, run_seed
from lterror.runner.summary import GenerateSummary

__all__ = ["GenerateSummary", "derive_seed", "run_seed", "reference_seed", "generate", "run_filename", "calibrate",
           "LOCK_NAME", "REFERENCES_FOLDER", "REFERENCE_FORMAT", "REFERENCE_FORMAT_VERSION"]
