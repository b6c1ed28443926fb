"""Run the cells of a batch that are not done yet, keep every result on disk, then write the tables."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from harvest.batch.backends import Backend, LocalBackend
from harvest.batch.grid import Cell
from sim.recording import write_json_atomic

EPISODES_DIR = "episodes"


@dataclass(frozen=True)
class BatchOutcome:
    """What a call did: cells skipped as done, run now, and failed (recorded with their error)."""

    skipped: int
    ran: int
    failed: int


def record_path(out: Path, cell: Cell) -> Path:
    return Path(out) / EPISODES_DIR / f"{cell.key}.json"


def load_record(path: Path) -> dict | None:
    """A cell's stored record, or None if missing or unreadable (an interrupted write leaves none)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def is_done(out: Path, cell: Cell) -> bool:
    """Finished earlier with this very config (failed cells run again)."""
    rec = load_record(record_path(out, cell))
    return rec is not None and rec.get("status") == "done" and rec.get("config") == cell.config


def run_batch(cells: Sequence[Cell], out: Path, backend: Backend | None = None,
              progress: Callable[[dict], None] | None = None) -> BatchOutcome:
    """Run the cells not done under `out`, writing each record atomically as it arrives."""
    out = Path(out)
    (out / EPISODES_DIR).mkdir(parents=True, exist_ok=True)
    backend = backend or LocalBackend()
    todo = [c for c in cells if not is_done(out, c)]
    by_key = {c.key: c for c in todo}
    failed = 0

    def on_result(result: dict) -> None:
        nonlocal failed
        cell = by_key[result["key"]]
        record = {"key": cell.key, "settings": cell.settings, "config": cell.config,
                  "backend": getattr(backend, "name", type(backend).__name__),
                  "threads_per_worker": backend.threads, **result}
        if not math.isfinite(record.get("wall_s", math.nan)):
            record["wall_s"] = None
        failed += record["status"] != "done"
        write_json_atomic(record_path(out, cell), record)
        if progress:
            progress(record)

    if todo:
        backend.run(todo, on_result)
    return BatchOutcome(skipped=len(cells) - len(todo), ran=len(todo), failed=failed)


def load_records(cells: Sequence[Cell], out: Path) -> list[dict]:
    """The stored records of the grid's cells, in grid order (cells not run yet are left out)."""
    recs = [load_record(record_path(out, c)) for c in cells]
    return [r for r, c in zip(recs, cells) if r is not None and r.get("config") == c.config]
