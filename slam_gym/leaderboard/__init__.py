"""The leaderboard: a grid of agents x env ids x parameter sweeps x seeds, run durably, summarised.

- Each finished episode is appended to ``results.jsonl`` in the output folder as one line, flushed and fsynced, the
  moment it completes; a restarted run with the same folder skips finished episodes and retries failed ones (an
  episode's newest record is the one the tables use). The file starts with a header
  line; a file without it (foreign) or with a line that does not parse (corrupt) is refused and left untouched.
  Every line carries the sha256 of its own content (``checksum``), so a line edited into other valid JSON (a
  parameter renamed, a figure changed) is refused the same way instead of reaching the tables; a file of an older
  format (without checksums) is refused with what to do. The checksum catches edits and damage, not forgery.
- The tables are built from the records in grid order, so they are the same whichever backend ran the episodes and
  however often the run was interrupted (up to the measured time, ``ms_per_step``).
- Outputs: ``results.csv`` (tidy long table: one row per episode and column), ``results.parquet`` (wide, when
  pyarrow is installed), ``leaderboard.md`` (one table per env and sweep value: mean and 95 % bootstrap interval,
  ranked on the agents' paired differences over the seeds they share, references fed truth shown but not ranked),
  ``leaderboard.html`` (the same tables, sortable, with the plots, in one self-contained file), PNG plots of each
  metric against each swept parameter.
- Backends: ``local`` (a process pool, ``workers`` processes) and ``ray`` (an existing cluster by address, or a local
  Ray started for the run).
"""

from __future__ import annotations

from ..evaluation import evaluate
from .backends import run_local, run_ray, run_task
from .grid import PRESETS, REPORT_COLUMNS, Grid, Task, agent_names, load_grid, resolve_agent
from .report import (LOWER_IS_BETTER, NEES_DOF, bootstrap_ci, html_report, markdown, paired_difference, plots,
                     rank_block, summarise, write_tables)
from .run import run_leaderboard
from .store import RESULTS_FILE, ResultsFileError, read_results

__all__ = ["Task", "Grid", "PRESETS", "load_grid", "resolve_agent", "agent_names", "evaluate", "run_leaderboard",
           "ResultsFileError", "summarise", "markdown", "plots", "write_tables", "bootstrap_ci", "run_task",
           "run_local", "run_ray", "read_results", "RESULTS_FILE", "LOWER_IS_BETTER", "NEES_DOF", "REPORT_COLUMNS",
           "html_report", "paired_difference", "rank_block"]
