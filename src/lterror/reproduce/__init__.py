"""``lterror reproduce``: the experiments of Celarek et al. (EGSR 2019), run and checked with numbers.

:func:`reproduce` renders each experiment's studies (resumable), analyses and reports them, and
checks the paper's findings (:mod:`lterror.reproduce.checks`), each as *measured value, interval,
threshold, verdict*, so that a regression anywhere (renderers, analysis, statistics) shows up as a
finding lost. The measures and their intervals are in :mod:`lterror.reproduce.measures`.
"""

from lterror.reproduce.checks import Finding
from lterror.reproduce.experiments import EXPERIMENTS, MODES
from lterror.reproduce.run import Outcome, findings_table, reproduce

__all__ = ["EXPERIMENTS", "MODES", "Finding", "Outcome", "findings_table", "reproduce"]
