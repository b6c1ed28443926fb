"""A batch's records -> episodes.csv, targets.csv and the pooled per-setting summary (summary.json/.md)."""

from __future__ import annotations

import csv
import io
import math
import statistics
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from harvest.batch.grid import SWEPT
from harvest.stats import wilson_interval
from perception.data.atomic import write_bytes_atomic
from sim.recording import write_json_atomic

HARVESTED = "harvested"
CUT_MISSED = "cut missed"

EPISODE_COLUMNS: tuple[str, ...] = (
    "key", "status", "error", "seed", *SWEPT, "targets", "detected", "cuts_attempted", "harvested",
    "in_scope_shoots", "unreachable_candidates", "duplicate_candidates", "detection_rate", "localization_success_rate",
    "cut_success_rate", "harvest_success_rate", "cycle_time_s_mean", "pick_error_mm_median", "pck_5mm", "pck_10mm",
    "pick_pck_5mm", "pick_pck_10mm", "oks_mean", "arm_tree_contacts", "sim_s", "wall_s")
TARGET_COLUMNS: tuple[str, ...] = (
    "key", "seed", *SWEPT, "target", "shoot_id", "detected", "pick_error_mm", "cut_attempted", "cut_error_mm",
    "cut_along_stem_mm", "cut_beside_stem_mm", "cut_success", "cycle_time_s", "arm_tree_contacts", "outcome")


def outcome(target: dict) -> str:
    """'harvested', or the reason a report target was not: its note without the figures in brackets or the
    explanation after a colon ("cut missed (14.5 mm)" -> "cut missed", "gate miss: ..." -> "gate miss"),
    else 'cut missed'."""
    if target["cut"]["success"]:
        return HARVESTED
    if target.get("note"):
        return target["note"].split(" (")[0].split(": ")[0]
    return CUT_MISSED if target["cut"]["attempted"] else "not attempted"


def _share(values: list[float], threshold: float) -> float | None:
    return sum(v <= threshold for v in values) / len(values) if values else None


def _picks(targets: list[dict]) -> list[float]:
    """Pick errors of detected targets, a missing estimate as +inf (a failure at every threshold)."""
    return [math.inf if t["pick_error_mm"] is None else t["pick_error_mm"] for t in targets if t["detected"]]


def episode_row(record: dict) -> dict:
    """One episodes.csv row (rates of a failed episode are empty)."""
    row = {"key": record["key"], "status": record["status"], "error": record.get("error", ""),
           "seed": record["settings"]["seed"], **{k: record["settings"][k] for k in SWEPT}}
    if record["status"] != "done":
        return row
    rep = record["report"]
    m, targets = rep["metrics"], rep["targets"]
    picks = _picks(targets)
    row.update(targets=len(targets), detected=sum(t["detected"] for t in targets),
               cuts_attempted=sum(t["cut"]["attempted"] for t in targets),
               harvested=sum(t["cut"]["success"] for t in targets),
               in_scope_shoots=m["in_scope_shoots"], unreachable_candidates=m["unreachable_candidates"],
               duplicate_candidates=m.get("duplicate_candidates", 0),  # absent from reports before session 13
               **{k: m[k] for k in ("detection_rate", "localization_success_rate", "cut_success_rate",
                                    "harvest_success_rate", "cycle_time_s_mean", "pick_error_mm_median", "oks_mean",
                                    "arm_tree_contacts")},
               pck_5mm=m["pck"]["5"], pck_10mm=m["pck"]["10"], pick_pck_5mm=_share(picks, 5.0),
               pick_pck_10mm=_share(picks, 10.0), sim_s=rep["timing"]["sim_s"], wall_s=rep["timing"]["wall_s"])
    return row


def target_rows(record: dict) -> list[dict]:
    """targets.csv rows of one finished episode."""
    if record["status"] != "done":
        return []
    base = {"key": record["key"], "seed": record["settings"]["seed"], **{k: record["settings"][k] for k in SWEPT}}
    return [{**base, "target": i, "shoot_id": t["shoot_id"], "detected": t["detected"],
             "pick_error_mm": t["pick_error_mm"], "cut_attempted": t["cut"]["attempted"],
             "cut_error_mm": t["cut"]["error_mm"], "cut_along_stem_mm": t["cut"].get("along_stem_mm"),
             "cut_beside_stem_mm": t["cut"].get("beside_stem_mm"), "cut_success": t["cut"]["success"],
             "cycle_time_s": t["cycle_time_s"], "arm_tree_contacts": t.get("arm_tree_contacts", 0),
             "outcome": outcome(t)} for i, t in enumerate(record["report"]["targets"])]


def _rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"successes": k, "trials": n, "rate": k / n if n else None,
            "ci95": [None if math.isnan(lo) else lo, None if math.isnan(hi) else hi]}


def cut_offsets(targets: list[dict]) -> list[tuple[float, float, bool]]:
    """(along, beside, harvested) in mm of every attempted cut whose offsets the report holds (report
    `cut.along_stem_mm` / `beside_stem_mm`: cuts on true shoots)."""
    return [(t["cut"]["along_stem_mm"], t["cut"]["beside_stem_mm"], bool(t["cut"]["success"])) for t in targets
            if t["cut"]["attempted"] and t["cut"].get("along_stem_mm") is not None
            and t["cut"].get("beside_stem_mm") is not None]


def missed_cut_split(targets: list[dict]) -> dict:
    """The missed cuts on true shoots split by where the blades closed: mostly along the stem (|along| > beside:
    the stem in the mouth, the height wrong) or mostly beside it; with the medians of |along| and beside over all
    of them (mm, None without such cuts)."""
    offs = [(abs(a), b) for a, b, ok in cut_offsets(targets) if not ok]
    return {"missed": len(offs), "along_stem": sum(a > b for a, b in offs), "beside_stem": sum(a <= b for a, b in offs),
            "along_mm_median": statistics.median(a for a, _ in offs) if offs else None,
            "beside_mm_median": statistics.median(b for _, b in offs) if offs else None}


def summarize(records: Sequence[dict]) -> list[dict]:
    """Per combination of the swept settings, pooled over seeds: stage rates with 95 % Wilson intervals
    (targets pooled as independent trials), cycle time, pick error, contacts and the outcome histogram."""
    groups: dict[tuple, list[dict]] = {}
    for rec in records:
        groups.setdefault(tuple(rec["settings"][k] for k in SWEPT), []).append(rec)
    out = []
    for settings, recs in groups.items():
        done = [r for r in recs if r["status"] == "done"]
        targets = [t for r in done for t in r["report"]["targets"]]
        detected = [t for t in targets if t["detected"]]
        picks = _picks(targets)
        localized = sum(p < r["report"]["config"]["localization_tolerance_m"] * 1000
                        for r in done for p in _picks(r["report"]["targets"]))
        attempted = [t for t in targets if t["cut"]["attempted"]]
        true_shoots = [t for t in targets if t["shoot_id"] is not None]
        cycles = [t["cycle_time_s"] for t in attempted if t["cycle_time_s"] is not None]
        finite_picks = [p for p in picks if math.isfinite(p)]
        out.append({
            "settings": dict(zip(SWEPT, settings)),
            "episodes": len(recs), "failed_episodes": len(recs) - len(done),
            "seeds": sorted(r["settings"]["seed"] for r in recs),
            "harvest": _rate(sum(t["cut"]["success"] for t in targets), len(targets)),
            # targets that matched no true shoot (a false detection, or a second placement of a shoot cut before):
            # lost targets in `harvest`; `harvest_true_shoots` leaves them out (reported beside it, not instead)
            "false_candidates": len(targets) - len(true_shoots),
            "harvest_true_shoots": _rate(sum(t["cut"]["success"] for t in true_shoots), len(true_shoots)),
            "detection": _rate(len(detected), len(targets)),
            "localization": _rate(localized, len(detected)),
            "cut": _rate(sum(t["cut"]["success"] for t in attempted), len(attempted)),
            "cycle_time_s_mean": statistics.fmean(cycles) if cycles else None,
            "pick_error_mm_median": statistics.median(finite_picks) if finite_picks else None,
            "pick_pck_10mm": _share(picks, 10.0),
            "arm_tree_contacts": sum(r["report"]["metrics"]["arm_tree_contacts"] for r in done),
            "outcomes": dict(Counter(outcome(t) for t in targets).most_common()),
            "missed_cuts": missed_cut_split(targets),
            # every attempted cut on a true shoot: [along, beside, harvested] (mm), for the cut_offsets figure
            "cut_offsets_mm": [[round(a, 2), round(b, 2), ok] for a, b, ok in cut_offsets(attempted)],
            "cut_tolerance_mm": next((1000 * r["report"]["config"]["cut_tolerance_m"] for r in done
                                      if "cut_tolerance_m" in r["report"]["config"]), None),
            "errors": dict(Counter(r.get("error", "").split(":")[0] for r in recs if r["status"] != "done")),
        })
    return out


def _csv_bytes(rows: list[dict], columns: Sequence[str]) -> bytes:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="raise", lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if row.get(k) is None else row.get(k, "")) for k in columns})
    return buf.getvalue().encode()


def _pct(rate: dict) -> str:
    if rate["rate"] is None:
        return "-"
    lo, hi = rate["ci95"]
    return f"{100 * rate['rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] ({rate['successes']}/{rate['trials']})"


def summary_markdown(summary: list[dict]) -> str:
    """summary.md: the per-setting table, then the outcome histogram."""
    fmt = lambda v, spec: "-" if v is None else format(v, spec)  # noqa: E731
    lines = ["# Batch summary", "", "Rates pooled over the seeds of each setting, with 95 % Wilson intervals "
             "(successes/trials); targets = attempted shoots plus in-scope shoots the survey missed.", "",
             "| " + " | ".join(SWEPT) + " | episodes (failed) | harvest | detection | localization | cut "
             "| cycle s | pick err mm (median) | contacts |",
             "|" + "---|" * (len(SWEPT) + 8)]
    for g in summary:
        s = g["settings"]
        lines.append("| " + " | ".join(str(s[k]) for k in SWEPT)
                     + f" | {g['episodes']} ({g['failed_episodes']}) | {_pct(g['harvest'])} | {_pct(g['detection'])}"
                     f" | {_pct(g['localization'])} | {_pct(g['cut'])} | {fmt(g['cycle_time_s_mean'], '.2f')}"
                     f" | {fmt(g['pick_error_mm_median'], '.2f')} | {g['arm_tree_contacts']} |")
    lines += ["", "## Outcomes (targets)", ""]
    for g in summary:
        s = g["settings"]
        label = ", ".join(f"{k}={s[k]}" for k in SWEPT)
        hist = "; ".join(f"{k}: {v}" for k, v in g["outcomes"].items()) or "no targets"
        lines.append(f"- {label}: {hist}")
        if g.get("false_candidates"):
            lines.append(f"  - targets that were no true shoot (false candidates, lost targets above): "
                         f"{g['false_candidates']}; harvest of the true-shoot targets {_pct(g['harvest_true_shoots'])}")
        mc = g.get("missed_cuts")
        if mc and mc["missed"]:
            lines.append(f"  - missed cuts on true shoots: {mc['missed']}; {mc['along_stem']} mostly along the stem (the "
                         f"stem in the mouth, the height wrong), {mc['beside_stem']} mostly beside it; median "
                         f"{mc['along_mm_median']:.1f} mm along, {mc['beside_mm_median']:.1f} mm beside")
        if g["errors"]:
            lines.append("  - failed episodes: " + "; ".join(f"{k}: {v}" for k, v in g["errors"].items()))
    return "\n".join(lines) + "\n"


def write_tables(records: Sequence[dict], out: Path) -> list[dict]:
    """episodes.csv, targets.csv, summary.json and summary.md under out (each atomically); the summary."""
    out = Path(out)
    write_bytes_atomic(out / "episodes.csv", _csv_bytes([episode_row(r) for r in records], EPISODE_COLUMNS))
    write_bytes_atomic(out / "targets.csv", _csv_bytes([row for r in records for row in target_rows(r)],
                                                       TARGET_COLUMNS))
    summary = summarize(records)
    write_json_atomic(out / "summary.json", {"swept": list(SWEPT), "groups": summary})
    write_bytes_atomic(out / "summary.md", summary_markdown(summary).encode())
    return summary
