"""Many harvest episodes over a grid of settings (`teasim batch`): grid, backends, tables, summary.

    from harvest.batch import BatchGrid, run_batch
    grid = BatchGrid(EpisodeConfig(), seeds=tuple(range(10)), wind_speeds_mps=(0.0, 3.0))
    run_batch(grid.cells(), Path("runs/batch"), backend=LocalBackend(workers=2))

Every cell is one `run_episode` of a fully recorded EpisodeConfig; its report is written atomically to
`DIR/episodes/<key>.json`, so a re-run skips what is done. docs/batch.md describes the outputs.
"""

from harvest.batch.backends import Backend, LocalBackend, RayBackend
from harvest.batch.grid import BatchGrid, Cell
from harvest.batch.run import BatchOutcome, run_batch

__all__ = ["Backend", "BatchGrid", "BatchOutcome", "Cell", "LocalBackend", "RayBackend", "run_batch"]
