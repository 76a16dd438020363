"""The analysis: many short runs in, one descriptor out (METHOD.md sections 3 and 4).

- :mod:`~lterror.analysis.driver`: :func:`analyze`, which validates, plans and schedules;
- :mod:`~lterror.analysis.kernel`: the chunk functions and their mergeable partial states;
- :mod:`~lterror.analysis.cache`: the reference-less cache, in huge-page memory or a file;
- :mod:`~lterror.analysis.inputs`: runs as files, folders or arrays, each counted once; references;
- :mod:`~lterror.analysis.statistics`: intervals, the tail diagnosis and the corrections;
- :mod:`~lterror.analysis.study`: :func:`analyze_study`, a whole study directory.
"""

from lterror.analysis.driver import CHANNELS, REGIONS, analyze
from lterror.analysis.inputs import refuse_identical_runs, refuse_repeated_runs
from lterror.analysis.kernel import BIAS_GROUPS
from lterror.analysis.statistics import REFERENCE_RECORD_FORMAT, bootstrap_mse_interval, reference_noise
from lterror.analysis.study import analyze_study

__all__ = ["BIAS_GROUPS", "CHANNELS", "REFERENCE_RECORD_FORMAT", "REGIONS", "analyze", "analyze_study",
           "bootstrap_mse_interval", "reference_noise", "refuse_identical_runs", "refuse_repeated_runs"]
