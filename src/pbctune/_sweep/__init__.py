"""Layer 7 (with `_paper`): sweeps over gains, equilibria and model parameters, on Dask.

Data flow: varied quantities (`_spec`) -> configurations and batches grouped by
compiled shape (`_plan`) -> model recipes rebuilt per worker (`_models`) ->
evaluation of a batch: vmapped true local rates, certificates (`_evaluate`) ->
execution in-process or on a Dask cluster (`_execute`), parts written per
finished batch (`_store`), progress (`_progress`) -> labelled dataset, CSV
(`_dataset`) and figures (`_figures`) -> `sweep` (`_sweep`).
"""

from ._sweep import sweep

__all__ = ["sweep"]
