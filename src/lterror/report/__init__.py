"""Figures and the HTML report.

- :func:`plot_ese` / :func:`ese_figure`: the error spectrum ensemble plot (paper style).
- :func:`plot_sdpp`, :func:`plot_covariance`, :func:`plot_mean_images`, :func:`plot_outliers`: images.
- :func:`integrand_curves`, :func:`descriptor_curves`, :func:`plot_mse_vs_n`: MSE versus N.
- :func:`compare`: equal-time comparison with intervals and an honest verdict.
- :func:`report`: one self-contained HTML page for a study directory or a folder of descriptors,
  e.g. ``lterror.report.report(study_dir, out=study_dir / "report")`` returns the ``index.html`` path.

All figures use matplotlib's headless Agg backend and are written atomically; the format follows the
output's suffix (.svg, .pdf or .png).
"""

from lterror.report._style import OKABE_ITO, palette
from lterror.report.compare import (PER_SECOND_CAVEAT, Row, agreement_notes, compare, mean_disagreement,
                                    ratio_interval, verdict)
from lterror.report.html import report
from lterror.report.images import (covariance_figure, mean_image_figure, outlier_figure, plot_covariance,
                                   plot_mean_images, plot_outliers, plot_sdpp, sdpp_figure, tonemap)
from lterror.report.mse_vs_n import (MseVsN, curves_from_runs, descriptor_curves, integrand_curves,
                                     mse_vs_n_figure, plot_mse_vs_n)
from lterror.report.plots import ese_figure, plot_ese

__all__ = ["OKABE_ITO", "PER_SECOND_CAVEAT", "MseVsN", "Row", "agreement_notes", "compare", "covariance_figure",
           "curves_from_runs", "descriptor_curves", "ese_figure", "integrand_curves", "mean_disagreement",
           "mean_image_figure", "mse_vs_n_figure", "outlier_figure", "palette", "plot_covariance", "plot_ese",
           "plot_mean_images", "plot_mse_vs_n", "plot_outliers", "plot_sdpp", "ratio_interval", "report",
           "sdpp_figure", "tonemap", "verdict"]
