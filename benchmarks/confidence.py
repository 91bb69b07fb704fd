"""Precision and recall of returned query poses against the "not found" threshold on λ.

Reads the per-query confidence tables that ``benchmarks/reloc.py --json FILE`` writes (every
posed query's inlier count, inlier ratio λ and error against ground truth, also those the
product's gate rejected) and prints, per scene and over all runs pooled, what each λ threshold
would return: queries returned, recall at 5 cm / 5° and 10 cm / 10° (over all queries, misses
included), and wrong poses (> 25 cm or 10°), the worst outcome for an AR app. No SLAM runs here: the thresholds only gate poses already found.

    python benchmarks/confidence.py RUN.json [RUN.json ...] [--thresholds 0.10 0.12 0.15 0.20]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

WRONG_TRANS_M, WRONG_ROT_DEG = 0.25, 10.0  # as aceslam.eval.reloc (this script needs no torch)
MIN_INLIERS = 12  # RansacConfig.min_inliers: fewer is "not found" at any λ


def runs_by_scene(paths: list[Path]) -> dict[str, list[dict]]:
    """scene → its runs (one ``ours`` row per SLAM seed, each with ``queries`` and ``confidence``)."""
    out: dict[str, list[dict]] = {}
    for path in paths:
        for scene, block in json.loads(path.read_text()).items():
            out.setdefault(scene, []).extend(r for r in block["ours"] if "confidence" in r)
    return out


def at_threshold(runs: list[dict], threshold: float) -> dict[str, float | int]:
    """Counts over ``runs`` when only queries with λ ≥ ``threshold`` are returned."""
    queries = sum(r["queries"] for r in runs)  # those with ground truth
    kept = [q for r in runs for q in r["confidence"] if q["ratio"] >= threshold and q["inliers"] >= MIN_INLIERS]
    within5 = sum(q["t_err_m"] <= 0.05 and q["r_err_deg"] <= 5.0 for q in kept)
    within10 = sum(q["t_err_m"] <= 0.10 and q["r_err_deg"] <= 10.0 for q in kept)
    wrong = sum(q["t_err_m"] > WRONG_TRANS_M or q["r_err_deg"] > WRONG_ROT_DEG for q in kept)
    return {"queries": queries, "returned": len(kept), "within5": within5, "within10": within10, "wrong": wrong}


def print_table(name: str, runs: list[dict], thresholds: list[float]) -> None:
    for t in thresholds:
        c = at_threshold(runs, t)
        n = max(int(c["queries"]), 1)
        print(
            f"{name} | {len(runs)} | {t:.2f} | {c['queries']} | {c['returned']} | "
            f"{100 * c['within5'] / n:.1f} | {100 * c['within10'] / n:.1f} | {c['wrong']}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="JSON files written by benchmarks/reloc.py --json")
    ap.add_argument("--thresholds", nargs="+", type=float, default=[0.10, 0.12, 0.15, 0.20])
    args = ap.parse_args()
    scenes = runs_by_scene(args.runs)
    print("scene | runs | λ ≥ | queries | returned | R@5cm5° % | R@10cm10° % | wrong (> 25 cm / 10°)")
    for scene, runs in scenes.items():
        print_table(scene, runs, args.thresholds)
    print_table("all", [r for runs in scenes.values() for r in runs], args.thresholds)


if __name__ == "__main__":
    main()
