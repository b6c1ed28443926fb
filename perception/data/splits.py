"""Deterministic train/val/test assignment from fractions and a seed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.checks import Checked, integer, non_negative, spec
from perception.errors import ConfigError

SPLITS: tuple[str, ...] = ("train", "val", "test")
FRACTION_SUM_TOLERANCE = 1e-6


@dataclass(frozen=True)
class SplitConfig(Checked):
    """Fractions of images per split (default 0.7/0.1/0.2, the paper's 7:2:1 train:test:val) and the shuffle seed."""

    train_fraction: float = spec(0.7, non_negative(), "share of images in train")
    val_fraction: float = spec(0.1, non_negative(), "share of images in val")
    test_fraction: float = spec(0.2, non_negative(), "share of images in test")
    seed: int = spec(0, integer(0), "shuffle seed")

    def check(self) -> None:
        """The fractions sum to 1."""
        total = float(sum(self.fractions))
        if abs(total - 1.0) > FRACTION_SUM_TOLERANCE:
            raise ConfigError(
                "train_fraction+val_fraction+test_fraction",
                self.fractions,
                f"must sum to 1 within {FRACTION_SUM_TOLERANCE:g}, sums to {total!r}",
            )

    @property
    def fractions(self) -> tuple[float, float, float]:
        """(train, val, test) fractions."""
        return (self.train_fraction, self.val_fraction, self.test_fraction)


def split_counts(num_images: int, config: SplitConfig) -> dict[str, int]:
    """Images per split: the fractions rounded by largest remainder, so the counts sum to `num_images`."""
    total = sum(config.fractions)
    exact = [f / total * num_images for f in config.fractions]
    counts = [int(np.floor(e)) for e in exact]
    # Hand the leftover images to the largest remainders; ties go to the earlier split; zero fractions get none.
    order = [i for i in sorted(range(3), key=lambda i: (-(exact[i] - counts[i]), i)) if config.fractions[i] > 0]
    for k in range(num_images - sum(counts)):
        counts[order[k % len(order)]] += 1
    return dict(zip(SPLITS, counts))


def assign_splits(num_images: int, config: SplitConfig) -> tuple[str, ...]:
    """The split name of each of `num_images` images, in input order; the same seed gives the same answer."""
    if num_images < 0:
        raise ConfigError("num_images", num_images, "must be >= 0")
    counts = split_counts(num_images, config)
    labels = np.array([name for name in SPLITS for _ in range(counts[name])], dtype=object)
    order = np.random.default_rng(config.seed).permutation(num_images)
    result = np.empty(num_images, dtype=object)
    result[order] = labels
    return tuple(str(x) for x in result)
