"""The trade-off tables of docs/pomcpow.md from `intersect figures`' CSVs: every setting of a turn and
density (time to cross, braking time, braking within the sensor's range, traffic peak deceleration,
waiting, success, collisions), then each TTC threshold's dominating pomcpow setting.

    python scripts/frontier_table.py FIGURES_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path

import polars as pl


def settings_table(tradeoff: pl.DataFrame) -> str:
    lines = ["| turn | density | setting | N | collisions | success | time to cross | braking | braking near | "
             "traffic peak decel | waiting |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in tradeoff.sort("scenario", "density", "policy", "ttc.threshold", "label",
                           descending=[True, False, True, False, False]).iter_rows(named=True):
        lines.append(f"| {r['scenario']} | {r['density']} | {r['label']} | {r['episodes']} | "
                     f"{100 * r['collision_rate']:.2f}% | {100 * r['success_rate']:.1f}% | "
                     f"{r['time_to_cross_mean']:.2f} s | {r['braking_time_mean']:.2f} s | "
                     f"{r['braking_near_mean']:.2f} s | {r['traffic_max_decel_mean']:.2f} | "
                     f"{r['waiting_time_mean']:.2f} s |")
    return "\n".join(lines)


def verdict_table(dominance: pl.DataFrame) -> str:
    lines = ["| turn | density | TTC threshold | dominated on braking time by | on braking near the junction by |"
             " waiting no more too |", "|---|---|---|---|---|---|"]
    for r in dominance.sort("scenario", "density", "ttc_threshold", descending=[True, False, False]).iter_rows(
            named=True):
        lines.append(f"| {r['scenario']} | {r['density']} | {r['ttc_threshold']} s | {r['dominated_by'] or '**none**'}"
                     f" | {r['dominated_by_near'] or '**none**'} | "
                     f"{'-' if r['also_waiting'] is None else ('yes' if r['also_waiting'] else 'no')} |")
    return "\n".join(lines)


def main() -> None:
    figures = Path(sys.argv[1])
    print(settings_table(pl.read_csv(figures / "beyond_tradeoff.csv")))
    print()
    print(verdict_table(pl.read_csv(figures / "beyond_dominance.csv")))


if __name__ == "__main__":
    main()
