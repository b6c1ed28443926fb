"""Sweep of the fusion window N, threshold T and rule on identical recorded frames (``teasim sweep``).

Every recording is cut into windows of the largest N (``window_ends``). Each window is observed
once (detect at its first frame, track, sample depth: :func:`perception.localize.observe_window`);
every smaller N takes the *last* N frames of that observation (:func:`slice_observation`), so all
(rule, N, T) are scored on the same keypoints, the same tracked pixel and the same ground-truth
frame, and differ only in the depth samples fused. The array rules are fused in one vectorised
call per (rule, N, T) over all windows; ``rs-temporal`` runs the SDK filter per window.

T only changes ``adaptive`` and ``adaptive-scaled``: the other rules are evaluated once per N and
their rows have an empty ``threshold_m`` (docs/sweep.md).

Statistics (:func:`summarize`): PCK counts a miss (no estimate) as a failure; the median and p95
errors are the same rank statistics, min t with PCK(t) >= 0.5 (0.95), so a miss ranks worst and
they are ``inf`` when more than half (5 %) of the keypoints are missed; the mean is over the
keypoints that were localized, with the share missed reported beside it.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception.data.atomic import write_bytes_atomic, write_text_atomic
from perception.detector import Detector
from perception.errors import ConfigError
from perception.fusion import RS_TEMPORAL_RULE
from perception.keypoints import KEYPOINT_NAMES, NUM_KEYPOINTS, PICK_INDEX, SKELETON
from perception.localize import (
    Observation,
    estimate,
    make_detector,
    observe_window,
    recording_detector_seed,
    slice_observation,
)
from perception.metrics3d import DEFAULT_OKS_K, keypoint_errors_mm, oks, pck, shoot_scale_mm
from perception.pipeline import (
    DEPTH_SAMPLINGS,
    KEYPOINT_SOURCES,
    PIPELINE_RULES,
    CameraModel,
    LocalizeConfig,
    LocalizeError,
    check_depth_range,
    check_frames,
    check_rule,
    check_threshold,
)
from perception.recording import Recording
from perception.rs_temporal import RsTemporalConfig, RsTemporalFilter
from perception.tracking import TrackerConfig

THRESHOLD_RULES: tuple[str, ...] = ("adaptive", "adaptive-scaled")  # the rules T changes
CSV_PCK_MM: tuple[float, ...] = (2.0, 5.0, 10.0, 20.0)
CURVE_STEP_MM = 0.5
CURVE_MAX_MM = 20.0
HEATMAP_PCK_MM = 5.0
FIGURES: tuple[str, ...] = ("fig14_points_3d.png", "fig15_pck_curves.png", "fig16_oks_per_keypoint.png",
                            "heatmap_pick_pck5.png")


def _columns() -> tuple[str, ...]:
    """sweep.csv columns (docs/sweep.md)."""
    cols = ["rule", "frames", "threshold_m", "n_windows", "n_pick", "n_keypoints"]
    for part in ("pick", "all"):
        cols += [f"{part}_pck_{t:g}mm" for t in CSV_PCK_MM]
    cols += ["mean_oks"]
    for part in ("pick", "all"):
        cols += [f"{part}_mean_mm", f"{part}_median_mm", f"{part}_p95_mm", f"{part}_median_vs_mean_gt_mm",
                 f"{part}_missed"]
    return tuple(cols + ["rejected_share"])


CSV_COLUMNS: tuple[str, ...] = _columns()


@dataclass(frozen=True)
class SweepConfig:
    """The grid and the fixed settings of one sweep."""

    frames: tuple[int, ...] = (1, 3, 5, 8, 10)
    thresholds_m: tuple[float, ...] = (0.002, 0.005, 0.01, 0.02, 0.05)
    rules: tuple[str, ...] = PIPELINE_RULES
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    keypoints: str = "redetect"  # per-frame keypoints: "redetect" (detect every frame) or "track" (LK chain)
    depth_sampling: str = "nearest-cluster"  # or "median" of the window
    detector: str = "oracle"
    pixel_noise_px: float = 1.0  # oracle
    miss_rate: float = 0.0  # oracle
    detector_seed: int = 0  # mixed with each recording's seed
    sample_window_px: int = 5
    scaled_k: float = 3.0
    rs_temporal: RsTemporalConfig = field(default_factory=RsTemporalConfig)
    window_stride: int | None = None  # frames between window ends (None = the largest N: disjoint windows)
    depth_range_m: tuple[float, float] | None = (0.3, 0.6)  # scored keypoints' true depth (None = all)

    def __post_init__(self) -> None:
        """Check the grid, naming the `teasim sweep` flag of each field."""
        if not self.frames:
            raise LocalizeError("--frames", self.frames, "needs at least one window length")
        object.__setattr__(self, "frames", tuple(sorted({check_frames("--frames", n) for n in self.frames})))
        if not self.thresholds_m:
            raise LocalizeError("--thresholds", self.thresholds_m, "needs at least one threshold")
        object.__setattr__(self, "thresholds_m",
                           tuple(sorted({check_threshold("--thresholds", t) for t in self.thresholds_m})))
        if not self.rules:
            raise LocalizeError("--rules", self.rules, "needs at least one rule")
        object.__setattr__(self, "rules", tuple(dict.fromkeys(check_rule("--rules", r) for r in self.rules)))
        if self.window_stride is not None:
            check_frames("--window-stride", self.window_stride)
        if self.keypoints not in KEYPOINT_SOURCES:
            raise LocalizeError("--keypoints", self.keypoints, f"choose from {' '.join(KEYPOINT_SOURCES)}")
        if self.depth_sampling not in DEPTH_SAMPLINGS:
            raise LocalizeError("--depth-sampling", self.depth_sampling, f"choose from {' '.join(DEPTH_SAMPLINGS)}")
        if self.depth_range_m is not None:
            object.__setattr__(self, "depth_range_m", check_depth_range("--depth-range-m", self.depth_range_m))
        try:
            self.localize_config()
        except LocalizeError as exc:  # the pipeline's checks name its field, not the flag
            raise LocalizeError(f"--{exc.field.replace('_', '-')}", exc.value, str(exc)) from None
        try:
            make_detector(self.detector, pixel_noise_px=self.pixel_noise_px, miss_rate=self.miss_rate)
        except ConfigError as exc:  # the detector's own checks name its field, not the flag
            raise LocalizeError(f"--{exc.field.replace('_', '-')}", exc.value, str(exc)) from None

    @property
    def max_frames(self) -> int:
        return self.frames[-1]

    def localize_config(self, rule: str = "kalman", frames: int | None = None,
                        threshold_m: float | None = None) -> LocalizeConfig:
        """The one pipeline's setting of a (rule, N, T) row; the episode runs the same config."""
        return LocalizeConfig(frames=frames or self.max_frames, rule=rule,
                              threshold_m=0.0 if threshold_m is None else threshold_m, keypoints=self.keypoints,
                              tracker=self.tracker, depth_sampling=self.depth_sampling,
                              sample_window_px=self.sample_window_px, scaled_k=self.scaled_k,
                              rs_temporal=self.rs_temporal, depth_range_m=self.depth_range_m)

    def combos(self) -> list[tuple[str, int, float | None]]:
        """(rule, N, T) of every row; T is None for the rules it does not change."""
        return [(rule, n, t) for rule in self.rules for n in self.frames
                for t in (self.thresholds_m if rule in THRESHOLD_RULES else (None,))]


def window_ends(n_recorded: int, n_frames: int, stride: int | None = None) -> list[int]:
    """Last-frame indices of the windows of ``n_frames`` in a recording, latest window at its last frame."""
    stride = n_frames if stride is None else stride
    return list(range(n_recorded - 1, n_frames - 2, -stride))[::-1]


@dataclass(frozen=True, eq=False)
class SweepResult:
    """Per (rule, N, T) combination c and scored shoot instance i (a shoot in one window), K = 8 keypoints."""

    config: SweepConfig
    combos: list[tuple[str, int, float | None]]
    errors_mm: np.ndarray  # (C, I, K) vs the last frame's truth; NaN = missed or not scored
    errors_vs_mean_mm: np.ndarray  # (C, I, K) vs the window-mean truth of that N
    estimates_world: np.ndarray  # (C, I, K, 3) m
    truth_world: np.ndarray  # (I, K, 3) m, last frame
    T_world_camera: np.ndarray  # (I, 4, 4) last frame
    has_truth: np.ndarray  # (I, K) scored keypoints
    scale_mm: np.ndarray  # (I,) OKS object scale
    rejected: dict[int, float]  # N -> share of tracked scored samples the consistency check rejected
    instances: list[tuple[str, int, int]]  # (recording folder, window end, shoot id)
    n_windows: int

    def combo_index(self, rule: str, n: int, t: float | None) -> int:
        """Index of a combination (T ignored for rules it does not change)."""
        return self.combos.index((rule, n, t if rule in THRESHOLD_RULES else None))


def _keep_scored(obs: Observation) -> np.ndarray:
    """Indices of the shoots of an observation with at least one scored keypoint."""
    return np.flatnonzero(obs.has_truth.any(axis=-1))


def observe_recording(recording: Recording, config: SweepConfig, detector: Detector | None = None,
                      progress: Callable[[], None] | None = None) -> list[Observation]:
    """One observation of the largest N per window of a recording."""
    camera = CameraModel.from_json(recording.camera)
    if detector is None:
        seed = recording_detector_seed(config.detector_seed, recording.ground_truth.get("seed", 0))
        detector = make_detector(config.detector, pixel_noise_px=config.pixel_noise_px, miss_rate=config.miss_rate,
                                 seed=seed)
    out = []
    for end in window_ends(len(recording), config.max_frames, config.window_stride):
        out.append(observe_window(recording, end, config.max_frames, detector, config.localize_config(), camera))
        if progress:
            progress()
    return out


def run_sweep(recordings: Sequence[Recording], config: SweepConfig = SweepConfig(),
              progress: Callable[[], None] | None = None) -> SweepResult:
    """Evaluate every (rule, N, T) of ``config`` on the windows of ``recordings``; ``progress`` ticks per step."""
    combos = config.combos()
    groups = []  # per recording: camera, observations (largest N) restricted to scored shoots
    for rec in recordings:
        obs = observe_recording(rec, config, progress=progress)
        groups.append((rec, CameraModel.from_json(rec.camera), obs))
    instances = [(str(rec.root), o.window.end, int(o.window.shoot_ids[s])) for rec, _, obs in groups
                 for o in obs for s in _keep_scored(o)]
    n_inst = len(instances)
    if n_inst == 0:
        raise LocalizeError("--recordings", [str(r.root) for r in recordings],
                            "no scored keypoint in any window (nothing visible in the depth range?)")
    C = len(combos)
    est = np.full((C, n_inst, NUM_KEYPOINTS, 3), np.nan)
    err_mean = np.full((C, n_inst, NUM_KEYPOINTS), np.nan)
    rejected = {}

    def cat(xs: list) -> np.ndarray:
        return np.concatenate(xs) if xs else np.zeros((0,))

    truth = cat([o.window.keypoints_world[-1][_keep_scored(o)] for _, _, obs in groups for o in obs])
    T_last = cat([np.repeat(o.window.T_world_camera[-1][None], len(_keep_scored(o)), 0)
                  for _, _, obs in groups for o in obs])
    has_truth = cat([o.has_truth[_keep_scored(o)] for _, _, obs in groups for o in obs])
    filters = {}
    try:
        for n in config.frames:
            sliced = [(cam, [slice_observation(o, n, config.localize_config(frames=n)) for o in obs])
                      for _, cam, obs in groups]
            flat = [(cam, o, _keep_scored(o)) for cam, obs in sliced for o in obs]
            mean_truth = cat([o.window.keypoints_world.mean(axis=0)[k] for _, o, k in flat])
            tracked = cat([o.tracks.valid[k] for _, o, k in flat]) & has_truth[..., None]
            rej = cat([o.rejected[k] for _, o, k in flat]) & has_truth[..., None]
            rejected[n] = float(rej.sum() / max(tracked.sum(), 1))
            for c, (rule, cn, t) in enumerate(combos):
                if cn != n:
                    continue
                lcfg = config.localize_config(rule, n, t)
                parts = []
                for cam, o, k in flat:
                    rs = None
                    if rule == RS_TEMPORAL_RULE:
                        key = (cam.intrinsics, cam.rs_temporal_config(config.rs_temporal))
                        if key not in filters:
                            filters[key] = RsTemporalFilter(cam.intrinsics, key[1])
                        rs = filters[key]
                    parts.append(estimate(o, lcfg, cam, rs).world[k])
                est[c] = cat(parts)
                err_mean[c] = keypoint_errors_mm(est[c] * 1000.0, mean_truth * 1000.0)
                if progress:
                    progress()
    finally:
        for f in filters.values():
            f.close()
    scored = has_truth[None]
    errors = np.where(scored, keypoint_errors_mm(est * 1000.0, truth[None] * 1000.0), np.nan)
    return SweepResult(config, combos, errors, np.where(scored, err_mean, np.nan), est, truth, T_last, has_truth,
                       shoot_scale_mm(truth * 1000.0), rejected, instances, sum(len(obs) for _, _, obs in groups))


def sweep_steps(recordings: Sequence[Recording], config: SweepConfig) -> int:
    """How many times ``run_sweep`` calls ``progress``: windows plus combinations."""
    windows = sum(len(window_ends(len(r), config.max_frames, config.window_stride)) for r in recordings)
    return windows + len(config.combos())


# ------------------------------------------------------------------ statistics
def rank_error_mm(errors_mm: np.ndarray, q: float) -> float:
    """min t with PCK(t) >= q over keypoints ``errors_mm`` (NaN = missed, ranked worst): inf if too many missed."""
    e = np.sort(np.where(np.isnan(errors_mm), np.inf, errors_mm).ravel())
    if e.size == 0:
        return math.nan
    return float(e[max(0, math.ceil(q * e.size) - 1)])


def error_stats(errors_mm: np.ndarray, vs_mean_mm: np.ndarray, prefix: str) -> dict[str, float]:
    """Mean (of localized), median, p95 (rank, misses worst), median vs window-mean truth, and share missed."""
    e = np.asarray(errors_mm, float).ravel()
    found = np.isfinite(e)
    return {f"{prefix}_mean_mm": float(e[found].mean()) if found.any() else math.nan,
            f"{prefix}_median_mm": rank_error_mm(e, 0.5), f"{prefix}_p95_mm": rank_error_mm(e, 0.95),
            f"{prefix}_median_vs_mean_gt_mm": rank_error_mm(np.asarray(vs_mean_mm, float).ravel(), 0.5),
            f"{prefix}_missed": float(1.0 - found.mean()) if e.size else math.nan}


def per_keypoint_oks(errors_mm: np.ndarray, scale_mm: np.ndarray, has_truth: np.ndarray,
                     k: np.ndarray = DEFAULT_OKS_K) -> np.ndarray:
    """(K,) mean over instances with truth of keypoint i's OKS term exp(-d^2 / (2 s^2 k_i^2)), misses 0."""
    out = np.full(errors_mm.shape[-1], np.nan)
    for i in range(errors_mm.shape[-1]):
        m = has_truth[:, i]
        if m.any():
            out[i] = float(oks(errors_mm[m, i:i + 1], scale_mm[m], k[i:i + 1]).mean())
    return out


def summarize(result: SweepResult) -> list[dict]:
    """One sweep.csv row (CSV_COLUMNS) per combination."""
    rows = []
    ht = result.has_truth
    shoots = ht.any(axis=-1)
    for c, (rule, n, t) in enumerate(result.combos):
        e, em = result.errors_mm[c], result.errors_vs_mean_mm[c]
        pick_e, all_e = e[ht[:, PICK_INDEX], PICK_INDEX], e[ht]
        row = {"rule": rule, "frames": n, "threshold_m": "" if t is None else t, "n_windows": result.n_windows,
               "n_pick": int(pick_e.size), "n_keypoints": int(all_e.size)}
        for part, errs in (("pick", pick_e), ("all", all_e)):
            vals = pck(errs, CSV_PCK_MM) if errs.size else np.full(len(CSV_PCK_MM), np.nan)
            row.update({f"{part}_pck_{tm:g}mm": float(v) for tm, v in zip(CSV_PCK_MM, vals)})
        row["mean_oks"] = float(np.nanmean(oks(e[shoots], result.scale_mm[shoots], DEFAULT_OKS_K, ht[shoots])))
        row.update(error_stats(pick_e, em[ht[:, PICK_INDEX], PICK_INDEX], "pick"))
        row.update(error_stats(all_e, em[ht], "all"))
        row["rejected_share"] = result.rejected[n]
        rows.append(row)
    return rows


def best_per_rule(rows: Sequence[dict]) -> dict[str, dict]:
    """Per rule, the row with the highest pick-point PCK@5 mm (then lowest pick median, then fewest frames)."""
    best: dict[str, dict] = {}
    key = lambda r: (-r["pick_pck_5mm"], r["pick_median_mm"], r["frames"], r["threshold_m"] or 0.0)  # noqa: E731
    for r in rows:
        if r["rule"] not in best or key(r) < key(best[r["rule"]]):
            best[r["rule"]] = r
    return best


def _fmt(value: object) -> str:
    """A CSV/table cell: floats with 4 significant digits, blanks kept."""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if math.isinf(value) else f"{value:.4g}")
    return str(value)


def csv_text(rows: Sequence[dict]) -> str:
    """sweep.csv content."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r[k]) for k in CSV_COLUMNS})
    return buf.getvalue()


TABLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("rule", "rule"), ("frames", "N"), ("threshold_m", "T m"), ("pick_pck_5mm", "pick PCK5"),
    ("pick_pck_10mm", "pick PCK10"), ("pick_median_mm", "pick med mm"), ("pick_p95_mm", "pick p95 mm"),
    ("all_pck_10mm", "all PCK10"), ("all_median_mm", "all med mm"), ("mean_oks", "OKS"),
    ("pick_missed", "pick miss"), ("rejected_share", "rejected"))


def table_text(rows: Sequence[dict]) -> str:
    """A fixed-width text table of the main columns."""
    cells = [[h for _, h in TABLE_COLUMNS]] + [[_fmt(r[k]) for k, _ in TABLE_COLUMNS] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(TABLE_COLUMNS))]
    return "\n".join("  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths)))
                     for row in cells)


# ------------------------------------------------------------------ figures
def _png(fig) -> bytes:
    """PNG bytes of a matplotlib figure (closed afterwards)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _threshold(row: dict) -> float | None:
    """A row's T, None where the rule has none."""
    return None if row["threshold_m"] == "" else row["threshold_m"]


def _label(row: dict) -> str:
    """Legend label of a rule at its best (N, T)."""
    t = row["threshold_m"]
    return f"{row['rule']} (N={row['frames']}" + (f", T={t:g} m)" if t != "" else ")")


def figure_pck_curves(result: SweepResult, best: dict[str, dict]) -> bytes:
    """Paper Fig. 15: PCK(t), t = 0..20 mm in 0.5 mm steps, per rule at its best (N, T); pick point and all."""
    import matplotlib.pyplot as plt

    t = np.arange(0.0, CURVE_MAX_MM + CURVE_STEP_MM / 2, CURVE_STEP_MM)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True, layout="constrained")
    ht = result.has_truth
    for rule, row in best.items():
        e = result.errors_mm[result.combo_index(rule, row["frames"], _threshold(row))]
        axes[0].plot(t, pck(e[ht[:, PICK_INDEX], PICK_INDEX], t), label=_label(row))
        axes[1].plot(t, pck(e[ht], t), label=_label(row))
    for ax, title in zip(axes, ("pick point", "all keypoints")):
        ax.set(title=f"PCK vs threshold: {title}", xlabel="threshold t (mm)", xlim=(0, CURVE_MAX_MM), ylim=(0, 1.02))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("PCK(t)")
    axes[1].legend(fontsize=8, loc="lower right")
    return _png(fig)


def figure_oks_per_keypoint(result: SweepResult, best: dict[str, dict]) -> bytes:
    """Paper Fig. 16: per-keypoint OKS term per rule at its best (N, T)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 4.2))
    width = 0.8 / max(len(best), 1)
    x = np.arange(NUM_KEYPOINTS)
    for j, (rule, row) in enumerate(best.items()):
        e = result.errors_mm[result.combo_index(rule, row["frames"], _threshold(row))]
        ax.bar(x + (j - (len(best) - 1) / 2) * width, per_keypoint_oks(e, result.scale_mm, result.has_truth),
               width, label=_label(row))
    ax.set_xticks(x, KEYPOINT_NAMES, rotation=20)
    ax.set(ylabel="OKS (per keypoint)", ylim=(0, 1.0), title="OKS per keypoint and rule")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def figure_points_3d(result: SweepResult, best: dict[str, dict], max_shoots: int = 3) -> bytes:
    """Paper Fig. 14: estimated vs true 3D keypoints (camera frame of the last frame) per rule at its best."""
    import matplotlib.pyplot as plt

    shown = np.flatnonzero(result.has_truth.sum(axis=-1) >= 4)[:max_shoots]
    if shown.size == 0:
        shown = np.flatnonzero(result.has_truth.any(axis=-1))[:max_shoots]
    cols = min(3, max(len(best), 1))
    rows = math.ceil(max(len(best), 1) / cols)
    fig = plt.figure(figsize=(4.6 * cols, 4.2 * rows))

    def cam(p: np.ndarray, i: int) -> np.ndarray:
        T = result.T_world_camera[i]
        return (p - T[:3, 3]) @ T[:3, :3] * 1000.0  # mm, camera frame

    for j, (rule, row) in enumerate(best.items()):
        ax = fig.add_subplot(rows, cols, j + 1, projection="3d")
        est = result.estimates_world[result.combo_index(rule, row["frames"], _threshold(row))]
        for n, i in enumerate(shown):
            gt, e = cam(result.truth_world[i], i), cam(est[i], i)
            m = result.has_truth[i]
            for a, b in SKELETON:
                ax.plot(*gt[[a, b]].T, color="0.4", lw=1)
            ax.scatter(*gt[m].T, color="k", s=14, label="ground truth" if n == 0 else None)
            ok = m & np.isfinite(e).all(axis=-1) & (np.linalg.norm(e - gt, axis=-1) < 100.0)
            ax.scatter(*e[ok].T, color="tab:red", s=14, marker="x", label="estimate" if n == 0 else None)
            ax.scatter(*e[ok][-1:].T if ok[PICK_INDEX] else np.zeros((3, 0)), color="tab:blue", s=40, marker="*")
        ax.set(title=_label(row), xlabel="x mm", ylabel="y mm", zlabel="depth mm")
        ax.tick_params(labelsize=6)
        if j == 0:
            ax.legend(fontsize=7)
    return _png(fig)


def figure_heatmap(rows: Sequence[dict], config: SweepConfig) -> bytes:
    """Pick-point PCK@5 mm over N x T per rule (rules T does not change have one column)."""
    import matplotlib.pyplot as plt

    rules = list(dict.fromkeys(r["rule"] for r in rows))
    cols = min(3, len(rules))
    nrows = math.ceil(len(rules) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.3 * cols, 3.6 * nrows), squeeze=False, layout="constrained")
    for ax in axes.ravel()[len(rules):]:
        ax.axis("off")
    for ax, rule in zip(axes.ravel(), rules):
        ts = list(config.thresholds_m) if rule in THRESHOLD_RULES else [""]
        grid = np.full((len(config.frames), len(ts)), np.nan)
        for r in rows:
            if r["rule"] == rule:
                grid[config.frames.index(r["frames"]), ts.index(r["threshold_m"])] = r["pick_pck_5mm"]
        im = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", aspect="auto", origin="lower")
        for (a, b), v in np.ndenumerate(grid):
            ax.text(b, a, f"{v:.2f}", ha="center", va="center", fontsize=7, color="w" if v < 0.6 else "k")
        ax.set_xticks(range(len(ts)), [f"{t * 1000:g}" if t != "" else "n/a" for t in ts])
        ax.set_yticks(range(len(config.frames)), config.frames)
        ax.set(title=rule, xlabel="T (mm)", ylabel="N (frames)")
    fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, label=f"pick-point PCK@{HEATMAP_PCK_MM:g} mm")
    return _png(fig)


def write_report(result: SweepResult, out: Path) -> tuple[list[dict], dict[str, dict]]:
    """Write sweep.csv and the figures into ``out`` (each file atomically); returns (rows, best per rule)."""
    import matplotlib

    matplotlib.use("Agg")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = summarize(result)
    best = best_per_rule(rows)
    write_text_atomic(out / "sweep.csv", csv_text(rows))
    figures = dict(zip(FIGURES, (figure_points_3d(result, best), figure_pck_curves(result, best),
                                 figure_oks_per_keypoint(result, best), figure_heatmap(rows, result.config))))
    for name, data in figures.items():
        write_bytes_atomic(out / name, data)
    return rows, best

