"""Time accounting by stage: wall seconds (physics, rendering, perception, fusion, IK, ...) for reports and
benchmarks, and simulated seconds (the cycle-time budget: which state and which motion the arm spends its
time in) with the same class on the simulation's clock."""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

STAGES: tuple[str, ...] = ("physics", "rendering", "perception", "fusion", "ik", "recording")


class StageTimer:
    """Accumulates seconds of `clock` (default: wall time) per stage; nested stages are charged to the
    innermost one only."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self.clock = clock
        self.seconds: dict[str, float] = defaultdict(float)
        self._stack: list[list] = []  # [stage, start, child seconds]
        self.t0 = clock()

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        entry: list[Any] = [name, self.clock(), 0.0]
        self._stack.append(entry)
        try:
            yield
        finally:
            self._stack.pop()
            total = self.clock() - entry[1]
            self.seconds[name] += total - entry[2]
            if self._stack:
                self._stack[-1][2] += total

    @property
    def current(self) -> str | None:
        """The innermost open stage's name (None outside every stage)."""
        return self._stack[-1][0] if self._stack else None

    def wall_s(self) -> float:
        """Seconds of the clock since the timer was made."""
        return self.clock() - self.t0

    def split(self) -> dict[str, float]:
        """Seconds per stage (every name of STAGES present), plus 'other' for the unaccounted rest."""
        out = {s: self.seconds.get(s, 0.0) for s in STAGES}
        out.update({k: v for k, v in self.seconds.items() if k not in out})
        out["other"] = max(0.0, self.wall_s() - sum(out.values()))
        return out


def budget_per_cycle(seconds: dict[str, float], cycles: int) -> dict[str, float]:
    """Mean seconds per cycle of each stage (e.g. per attempted cut), largest first; {} when cycles < 1."""
    if cycles < 1:
        return {}
    return {k: v / cycles for k, v in sorted(seconds.items(), key=lambda kv: -kv[1])}
