"""Reading a run store: grouping runs, aggregating seeds, curves on a common axis, figures.

One grouping and one aggregate for every tool that reads runs (``examples/plot.py``,
``examples/summarize.py`` and the experiment suite, ``examples/experiments.py``):

- :func:`~equievo.analysis.grouping.group_runs`: runs are grouped by task and by every
  config value that differs between them except the seed (and the settings that do not
  change what a run computes: :data:`~equievo.analysis.grouping.IGNORED_KEYS`); two
  presets are two groups, and a seed that appears twice in a group is counted once and
  reported as a duplicate.
- :func:`~equievo.analysis.aggregate.mean_std`: the mean and the **sample** standard
  deviation (``ddof=1``) over seeds, the same as
  :class:`equievo.configs.experiments.Summary`; ``±`` means that everywhere.
- :func:`~equievo.analysis.curves.common_axis`: each group's seeds interpolated onto one
  shared grid of frames (or of wall-clock seconds) covering the range every seed reached.
- :func:`~equievo.analysis.milestones.first_above`: the first iteration (its frames and
  training seconds) at which a metric passed a level, e.g. the first training episode that
  reached a goal; :func:`~equievo.analysis.milestones.run_record`: a run's line of a table.
- :func:`~equievo.analysis.figures.plot_groups`: one panel per task, readable labels, a
  labelled band, the legend below each panel, PNG and PDF.
"""

from equievo.analysis.aggregate import AGGREGATE, mean_std
from equievo.analysis.curves import common_axis, smooth
from equievo.analysis.grouping import RunGroup, group_runs
from equievo.analysis.milestones import Milestone, first_above, run_record
from equievo.analysis.names import METHOD_LABELS, TASK_NAMES, metric_label
from equievo.analysis.runs import Run, load_runs, read_series, run_series

__all__ = [
    "AGGREGATE",
    "METHOD_LABELS",
    "Milestone",
    "TASK_NAMES",
    "Run",
    "RunGroup",
    "common_axis",
    "first_above",
    "group_runs",
    "load_runs",
    "mean_std",
    "metric_label",
    "read_series",
    "run_record",
    "run_series",
    "smooth",
]
