"""A markdown table of run directories, each named by the config fields it sets off the defaults
(policy, scenario, density and seed aside, which get columns): N, collisions, success, time to
cross, braking time, braking near the junction, traffic peak deceleration, waiting. For probe runs
whose settings are spread over many fields (docs/pomcpow.md's tuning tables).

    python scripts/settings_table.py RUN_DIR...
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from analysis.aggregate import config_defaults, group_metrics
from analysis.cache import run_episodes

SHOWN = ("config.policy", "config.scenario", "config.world.density")


def setting(row: dict[str, Any]) -> str:
    """The run's policy and the fields of that policy's config it sets off their defaults."""
    defaults = config_defaults()
    policy = row["config.policy"]
    changed = {k.removeprefix("config."): v for k, v in row.items()
               if k in defaults and k not in SHOWN and v != defaults[k]}
    if policy == "ttc":
        return f"TTC {changed.get('ttc.threshold', defaults['config.ttc.threshold'])}"
    own = [f"{k.removeprefix(policy + '.')}={v}" for k, v in sorted(changed.items()) if k.startswith(policy + ".")]
    return " ".join([policy, *own]) if own else f"{policy} (defaults)"


def row(run: Path) -> str:
    episodes = run_episodes(run)
    m = group_metrics(episodes, ["policy"])[0]
    first = episodes.row(0, named=True)
    return (f"| {run.name} | {first['scenario']} | {first['density']} | {setting(first)} | {m['episodes']} | "
            f"{100 * m['collision_rate']:.2f}% | {100 * m['success_rate']:.1f}% | {m['time_to_cross_mean']:.2f} s | "
            f"{m['braking_time_mean']:.2f} s | {m['braking_near_mean']:.2f} s | {m['traffic_max_decel_mean']:.2f} | "
            f"{m['waiting_time_mean']:.2f} s |")


def main() -> None:
    print("| run | turn | density | setting | N | collisions | success | time to cross | braking | braking near |"
          " traffic peak decel | waiting |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for run in map(Path, sys.argv[1:]):
        print(row(run))


if __name__ == "__main__":
    main()
