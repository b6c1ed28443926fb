"""A batch's figures: harvest rate against wind speed per setting, the outcome of every target, and where every
cut closed relative to the true stem."""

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
    """harvest_vs_wind.png, outcomes.png and cut_offsets.png under out; returns their paths."""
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
    tab10 = plt.get_cmap("tab10").colors  # type: ignore[attr-defined]  # a ListedColormap: it has them
    failure_colours = [c for c in tab10 if c != tab10[2]]  # no green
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
    paths.append(_cut_offsets(plt, summary, varying, out / "cut_offsets.png"))
    return paths


def _cut_offsets(plt, summary: list[dict], varying: list[str], path: Path, view_mm: float = 30.0) -> Path:
    """One panel per setting: each attempted cut on a true shoot at (beside, along) the true stem, harvested in
    green and missed in red, with the scorer's tolerance as a half circle (a cut counts within it); cuts farther
    than `view_mm` either way are drawn as crosses on the panel's edge."""
    import numpy as np

    n = max(len(summary), 1)
    cols = min(n, 4)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(max(4.6, 3.4 * cols), 4.2 * rows), squeeze=False)
    for ax in axes.ravel()[len(summary):]:
        ax.axis("off")
    for ax, g in zip(axes.ravel(), summary):
        pts = np.array(g.get("cut_offsets_mm") or [], float).reshape(-1, 3)
        along, beside = pts[:, 0], pts[:, 1]
        out = (np.abs(along) > view_mm) | (beside > view_mm)
        for ok, colour, label in ((1.0, "tab:green", "harvested"), (0.0, "tab:red", "missed")):
            sel = pts[:, 2] == ok
            ax.scatter(beside[sel & ~out], along[sel & ~out], s=10, color=colour, alpha=0.7,
                       label=f"{label} ({int(sel.sum())})")
            ax.scatter(np.minimum(beside[sel & out], view_mm), np.clip(along[sel & out], -view_mm, view_mm),
                       s=22, color=colour, marker="x")
        tol = g.get("cut_tolerance_mm")
        if tol:
            a = np.linspace(-np.pi / 2, np.pi / 2, 91)
            ax.plot(tol * np.cos(a), tol * np.sin(a), color="0.4", lw=1, ls="--", label=f"tolerance {tol:g} mm")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_xlim(0.0, view_mm)
        ax.set_ylim(-view_mm, view_mm)
        ax.set_aspect("equal")
        ax.set_title(f"{_label(g['settings'], varying)}, {g['settings']['wind_speed_mps']:g} m/s"
                     + (f" ({int(out.sum())} beyond {view_mm:g} mm: x)" if out.any() else ""), fontsize=8)
        ax.set_xlabel("beside the stem (mm)")
        ax.set_ylabel("along the stem (mm, + up)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("Where each cut closed, from the true pick point", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path
