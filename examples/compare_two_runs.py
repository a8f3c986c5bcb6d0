# ---
# jupyter:
#   jupytext:
#     formats: py:percent
# ---

# %% [markdown]
# # Two runs side by side
#
# Loads two run directories with `analysis.api` (docs/api.md), compares their per-episode metrics,
# how far their belief's predictions erred, and how hard each policy accelerated, and plots it.
# Make two small runs first, e.g.
#
#     intersect run --policy ttc --episodes 10 --seed 1 --out runs/a
#     intersect run --policy pomcpow --episodes 10 --seed 1 --out runs/b
#
# then run this file (`python examples/compare_two_runs.py`) or open it as a notebook with jupytext.
# INTERSECT_RUN_A, INTERSECT_RUN_B and INTERSECT_FIGURE override the paths.

# %%
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import polars as pl  # noqa: E402

from analysis import api  # noqa: E402

run_a = Path(os.environ.get("INTERSECT_RUN_A", "runs/a"))
run_b = Path(os.environ.get("INTERSECT_RUN_B", "runs/b"))
figure = Path(os.environ.get("INTERSECT_FIGURE", "compare_two_runs.png"))

# %% [markdown]
# ## Per-episode metrics: one row per episode, every metric and config field a column

# %%
episodes = api.episodes([run_a, run_b])
summary = (episodes.group_by("run", maintain_order=True)
           .agg(pl.col("policy").first(), pl.len().alias("N"), pl.col("collision").mean().alias("collision_rate"),
                pl.col("success").mean().alias("success_rate"), pl.col("time_to_cross").mean(),
                pl.col("braking_time").mean()))
print(summary)

# %% [markdown]
# ## Per step: the belief's prediction error 1 s ahead, per run

# %%
steps = api.steps([run_a, run_b])
horizon = "pred_error_h4"  # 4 x belief.prediction_dt (0.25 s) = 1 s ahead
errors = steps.filter(pl.col(horizon).is_not_null()).group_by("run", maintain_order=True).agg(
    pl.col(horizon).mean().alias("mean_error_1s"), pl.len().alias("predictions"))
print(errors)

# %% [markdown]
# ## Per decision: the actions each policy chose (TTC's rule commands any acceleration: rounded to 1 m/s^2)

# %%
decisions = api.decisions([run_a, run_b]).with_columns(pl.col("accel").round(0).alias("action"))
actions = decisions.group_by("run", "action").len().sort("run", "action")
print(actions)

# %% [markdown]
# ## The plot: time to cross per episode, and the share of each action

# %%
fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
for k, (run, policy) in enumerate(summary.select("run", "policy").iter_rows()):
    times = episodes.filter(pl.col("run") == run)["time_to_cross"].drop_nulls().to_list()
    left.scatter([k] * len(times), times, label=f"{policy} (N={len(times)})")
    share = decisions.filter(pl.col("run") == run)["action"].value_counts(normalize=True).sort("action")
    right.bar([a + 0.3 * (k - 0.5) for a in share["action"].to_list()], share["proportion"].to_list(), width=0.3,
              label=policy)
left.set(xticks=range(summary.height), xticklabels=summary["policy"].to_list(), ylabel="time to cross (s)",
         title="time to cross per successful episode")
left.legend(loc="best")
right.set(xlabel="action: acceleration, rounded (m/s$^2$)", ylabel="share of decisions", title="actions chosen")
right.legend(loc="best")
fig.tight_layout()
fig.savefig(figure, dpi=100)
print(f"wrote {figure}")
