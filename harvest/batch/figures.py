"""A batch's figures: harvest rate against wind speed per setting, and the outcome of every target."""

from __future__ import annotations

import io
from pathlib import Path

from harvest.batch.grid import SWEPT
from harvest.batch.tables import HARVESTED
from perception.data.atomic import write_bytes_atomic


def _label(settings: dict, varying: list[str]) -> str:
    return ", ".join(f"{k}={settings[k]}" for k in varying) or settings["detector"]


def _save(fig, path: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_bytes_atomic(path, buf.getvalue())


def write_figures(summary: list[dict], out: Path) -> list[Path]:
    """harvest_vs_wind.png and outcomes.png under out; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    varying = [k for k in SWEPT if k != "wind_speed_mps" and len({str(g["settings"][k]) for g in summary}) > 1]
    lines: dict[str, list[dict]] = {}
    for g in summary:
        lines.setdefault(_label(g["settings"], varying), []).append(g)

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, groups in sorted(lines.items()):
        groups = sorted((g for g in groups if g["harvest"]["rate"] is not None),
                        key=lambda g: g["settings"]["wind_speed_mps"])
        if not groups:
            continue
        x = [g["settings"]["wind_speed_mps"] for g in groups]
        y = [100 * g["harvest"]["rate"] for g in groups]
        err = [[100 * (g["harvest"]["rate"] - g["harvest"]["ci95"][0]) for g in groups],
               [100 * (g["harvest"]["ci95"][1] - g["harvest"]["rate"]) for g in groups]]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=4, label=label)
    ax.set_xlabel("mean wind speed (m/s)")
    ax.set_ylabel("harvest success (% of targets)")
    ax.set_ylim(0, 105)
    ax.set_title("Harvest rate with 95 % Wilson intervals")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths = [out / "harvest_vs_wind.png"]
    _save(fig, paths[0])
    plt.close(fig)

    reasons = sorted({r for g in summary for r in g["outcomes"]}, key=lambda r: (r != HARVESTED, r))
    fig, ax = plt.subplots(figsize=(10.0, 0.5 * len(summary) + 1.8))
    names = [f"{_label(g['settings'], varying)}, {g['settings']['wind_speed_mps']:g} m/s" for g in summary]
    left = [0.0] * len(summary)
    failure_colours = [c for c in plt.get_cmap("tab10").colors if c != plt.get_cmap("tab10").colors[2]]  # no green
    for i, reason in enumerate(reasons):
        n = [g["outcomes"].get(reason, 0) for g in summary]
        colour = "tab:green" if reason == HARVESTED else failure_colours[(i - 1) % len(failure_colours)]
        ax.barh(names, n, left=left, color=colour, label=reason)
        left = [a + b for a, b in zip(left, n)]
    ax.set_xlabel("targets")
    ax.set_title("Outcome of every target")
    ax.invert_yaxis()
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    paths.append(out / "outcomes.png")
    _save(fig, paths[1])
    plt.close(fig)
    return paths
