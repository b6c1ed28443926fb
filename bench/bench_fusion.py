"""Benchmark: vectorised fuse_depth vs a plain per-sequence Python loop on the same keypoint sequences.

10,000 keypoint depth sequences x 100 (rule, N, T) combinations. Both implementations run in this
one process, side by side, and their results are checked to agree (estimator codes and valid
counts exactly, depths and sigmas to 1e-12 m: the two sum in different orders). The figures are
printed; nothing is asserted about speed.

    .venv/bin/python bench/bench_fusion.py [--sequences 10000] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.fusion import (  # noqa: E402
    ARRAY_RULES,
    DEFAULT_BASELINE_M,
    DEFAULT_FOCAL_PX,
    DEFAULT_SUBPIXEL_PX,
    Estimator,
    fuse_depth,
    rms_z_m,
)

WINDOWS_N = (2, 3, 5, 10, 20)
THRESHOLDS_M = (0.005, 0.01, 0.02, 0.05)
K = 3.0
NONE, SINGLE, MEAN, MEDIAN = (int(e) for e in Estimator)


def make_sequences(count: int, n_max: int, seed: int) -> np.ndarray:
    """Depth sequences (count, n_max) in metres: D435 noise at 0.3-2 m, 10 % outliers (5-30 cm), 10 % holes."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.3, 2.0, size=(count, 1))
    x = z + rng.normal(size=(count, n_max)) * rms_z_m(z)
    outlier = rng.random(x.shape) < 0.1
    x = np.where(outlier, x + rng.choice([-1.0, 1.0], x.shape) * rng.uniform(0.05, 0.30, x.shape), x)
    return np.where(rng.random(x.shape) < 0.1, 0.0, x)  # continuous values: no exact ties at sigma == T


def fuse_one(samples: list[float], threshold_m: float, rule: str) -> tuple[float, int, int, float]:
    """Reference fusion of one sequence in plain Python: (d_hat, estimator code, n_valid, sigma)."""
    valid = [s for s in samples if s == s and s != 0.0]
    n = len(valid)
    if n == 0:
        return (math.nan, NONE, 0, math.nan)
    mean = sum(valid) / n
    sigma = math.sqrt(sum((s - mean) ** 2 for s in valid) / n)
    ordered = sorted(valid)
    median = 0.5 * (ordered[(n - 1) // 2] + ordered[n // 2])
    if rule == "single":
        last = samples[-1]
        ok = last == last and last != 0.0
        return (last if ok else math.nan, SINGLE if ok else NONE, n, sigma)
    if rule == "mean":
        return (mean, MEAN, n, sigma)
    if rule == "median":
        return (median, MEDIAN, n, sigma)
    t = threshold_m
    if rule == "adaptive-scaled":
        t = max(threshold_m, K * median * median * DEFAULT_SUBPIXEL_PX / (DEFAULT_FOCAL_PX * DEFAULT_BASELINE_M))
    return (mean, MEAN, n, sigma) if sigma <= t else (median, MEDIAN, n, sigma)


def same(vectorised: tuple[np.ndarray, ...], looped: list[tuple[float, int, int, float]]) -> float:
    """Check both results agree; return the largest depth/sigma difference in metres."""
    ref = np.array(looped, dtype=float)
    d_hat, code, n_valid, sigma = vectorised
    if not (np.array_equal(code, ref[:, 1]) and np.array_equal(n_valid, ref[:, 2])):
        raise AssertionError("estimator codes or valid counts differ between the implementations")
    worst = 0.0
    for ours, theirs in ((d_hat, ref[:, 0]), (sigma, ref[:, 3])):
        if not np.array_equal(np.isnan(ours), np.isnan(theirs)):
            raise AssertionError("NaN patterns differ between the implementations")
        diff = np.nan_to_num(np.abs(ours - theirs))
        worst = max(worst, float(diff.max()))
    if worst > 1e-12:
        raise AssertionError(f"fused depths differ by {worst:.3g} m")
    return worst


def main() -> None:
    """Run every combination with both implementations and print the timings."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    data = make_sequences(args.sequences, max(WINDOWS_N), args.seed)
    rows = [(rule, n, t) for rule in ARRAY_RULES for n in WINDOWS_N for t in THRESHOLDS_M]
    per_rule: dict[str, list[float]] = {rule: [0.0, 0.0] for rule in ARRAY_RULES}
    worst = 0.0
    for rule, n, t in rows:
        window = data[:, -n:]  # the last n frames of each sequence
        lists = window.tolist()
        start = time.perf_counter()
        result = fuse_depth(window, t, rule, k=K)
        vec_s = time.perf_counter() - start
        start = time.perf_counter()
        looped = [fuse_one(seq, t, rule) for seq in lists]
        loop_s = time.perf_counter() - start
        worst = max(worst, same((result.d_hat, result.rule_used, result.n_valid, result.sigma), looped))
        per_rule[rule][0] += vec_s
        per_rule[rule][1] += loop_s
    print(f"fusion bench: {args.sequences} sequences x {len(rows)} (rule, N, T) combinations, "
          f"N in {WINDOWS_N}, T in {THRESHOLDS_M} m")
    print(f"{'rule':<16}{'vectorised s':>14}{'python loop s':>15}{'ratio':>9}")
    for rule, (vec_s, loop_s) in per_rule.items():
        print(f"{rule:<16}{vec_s:>14.3f}{loop_s:>15.3f}{loop_s / vec_s:>8.1f}x")
    vec_total = sum(v for v, _ in per_rule.values())
    loop_total = sum(lp for _, lp in per_rule.values())
    print(f"{'total':<16}{vec_total:>14.3f}{loop_total:>15.3f}{loop_total / vec_total:>8.1f}x")
    print(f"results agree: codes and counts identical, largest depth/sigma difference {worst:.2e} m")


if __name__ == "__main__":
    main()
