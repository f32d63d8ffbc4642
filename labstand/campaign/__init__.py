"""Campaigns: one analysis over many sessions, on one machine or a Dask cluster, gathered in one table.

>>> import labstand.campaign as campaign                                    # doctest: +SKIP
>>> df = campaign.run(["runs/"], "fit", workers=2, out="fits.parquet")      # doctest: +SKIP
>>> df = campaign.run(paths, campaign.FitTask(free="tension,kv_damping"), client=my_client)  # doctest: +SKIP

A campaign maps the same per-source function the command line uses (:mod:`.tasks`: ``labstand fit``,
``identify``, ``reprocess``) over sources (:mod:`.sources`); each source is one task; workers get paths and
return small rows; the table (:mod:`.table`, Parquet or CSV) is the product, written as results arrive, so
a killed campaign re-run with the same table does only the rest. Dask lives only in :mod:`.engine`; with
``workers=1`` nothing of Dask is imported. Monte-Carlo design studies on fitted parameters:
:mod:`.study`.

Importing this package does not import Dask.
"""

from labstand.campaign.engine import available_cores, open_engine
from labstand.campaign.runner import CampaignOutcome, execute, run, run_source
from labstand.campaign.sources import expand_sources
from labstand.campaign.table import RUN_COLUMNS, read_table, write_table
from labstand.campaign.tasks import TASKS, FitTask, IdentifyTask, ReprocessTask, Task, fit_row, task_named

__all__ = [
    "CampaignOutcome", "FitTask", "IdentifyTask", "RUN_COLUMNS", "ReprocessTask", "TASKS", "Task",
    "available_cores", "execute", "expand_sources", "fit_row", "open_engine", "read_table", "run", "run_source",
    "task_named", "write_table",
]
