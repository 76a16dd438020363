"""lterror: quantify the error of light transport algorithms.

Implements Celarek, Jakob, Wimmer and Lehtinen, "Quantifying the Error of Light Transport
Algorithms" (EGSR 2019): from N short, independent renderings, the expected MSE and its variance,
the per-pixel standard deviation image and the error spectrum ensemble.

>>> import lterror
>>> d = lterror.analyze("runs/", reference="reference.exr")   # doctest: +SKIP
>>> d.label, d.mse_ci95                                         # doctest: +SKIP
"""

from lterror.analysis import analyze
from lterror.convergence import convergence
from lterror.descriptor import Descriptor, load
from lterror.errors import InputError, LterrorError, LterrorWarning, RenderError, StudyError
from lterror.maps import bias_map, winner_map

__version__ = "0.1.0"

__all__ = ["Descriptor", "InputError", "LterrorError", "LterrorWarning", "RenderError", "StudyError", "analyze",
           "bias_map", "convergence", "load", "winner_map"]
