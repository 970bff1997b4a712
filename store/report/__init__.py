"""Showing a library: the report (numbers, HTML) and every plot.

* ``_report``: :func:`report` (size, parameters, string statistics, segment durations)
  and its self-contained HTML page.
* ``_plots``: the structure figure (Fig. 1) and the variant figure (Fig. 2).
* ``_plots_retarget``: the six-target retargeting figure.
* ``_plots_reach``: the reach envelope of the library for two bodies (``plot reach``).
"""

from ._plots import plot_structure, plot_variant, structure_figure, variant_figure
from ._plots_reach import draw_reach_figure, reach_envelope, reach_figure
from ._plots_retarget import draw_retarget_figure, retarget_figure, six_targets
from ._report import Report, render_report_html, report, report_figures, write_report_html

__all__ = [
    "Report",
    "draw_reach_figure",
    "draw_retarget_figure",
    "plot_structure",
    "plot_variant",
    "reach_envelope",
    "reach_figure",
    "render_report_html",
    "report",
    "report_figures",
    "retarget_figure",
    "six_targets",
    "structure_figure",
    "variant_figure",
    "write_report_html",
]
