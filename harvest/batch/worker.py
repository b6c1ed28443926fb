"""What one worker does with one cell: build the config, run the episode, return its report (never raise)."""

from __future__ import annotations

import os
import time
import traceback


def set_threads(threads: int) -> None:
    """Torch's intra-op threads (and the BLAS pools') for this process."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    import torch

    torch.set_num_threads(threads)


def run_cell(key: str, config: dict, threads: int) -> dict:
    """One episode of `config` -> {"key", "status": "done", "report"} or {"key", "status": "error", "error", ...}."""
    import sim  # noqa: F401  (MUJOCO_GL before mujoco)

    t0 = time.perf_counter()
    try:
        set_threads(threads)
        from harvest.cli import version
        from harvest.episode import EpisodeConfig, run_episode
        from harvest.report import build_report

        report = build_report(run_episode(EpisodeConfig.from_dict(config)), version())
        return {"key": key, "status": "done", "report": report, "wall_s": time.perf_counter() - t0}
    except Exception as exc:  # a crashed episode is a result of the batch, not the end of it
        return {"key": key, "status": "error", "error": f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(), "wall_s": time.perf_counter() - t0}
