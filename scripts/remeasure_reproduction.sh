#!/usr/bin/env bash
# Re-measure the reproduction (docs/RESULTS.md) after a change of pomcp's random streams: re-run
# ONLY its POMCP run directories, with the seeds, episodes and settings they were first run with,
# into NEW_ROOT, then `intersect report` over them and the unchanged TTC/random directories.
#
#   scripts/remeasure_reproduction.sh NEW_ROOT [OLD_ROOT]      (OLD_ROOT: default /tmp)
#
# Resumable: run it again with the same arguments and it finishes what is missing (each run and
# sweep with --resume, a finished one in seconds). Environment: PYTHON (default .venv/bin/python),
# WORKERS (default 2), SAMPLE=N (N episodes per directory instead of the original counts: a trial
# of the script, not the re-measurement; use another NEW_ROOT for it).
#
# What was run for docs/RESULTS.md (its line 3 names the directories):
# * tables/pomcp-left, tables/pomcp-right: `intersect run --policy pomcp --scenario S --episodes 1000
#   --seed 2017 --out /tmp/tables/pomcp-S`, defaults otherwise (density 0.2). The seed is not written
#   down; it was recovered from docs/results-discussion.md: with run seed 2017, episode ep-00331 of
#   the left turn is the collision it describes (eastbound car, 0.3 m/s, after 50.8 s blocked), at
#   62f051e (where the tables were made) and on main; seeds 0-30, 42, 100, 1000, 2024-2026, 12345,
#   4, 5 and table5_left.toml's point seed give a success there. For the right turn (no failure to
#   match) 2017 is assumed, as for every table directory.
# * sweeps/fig5: the POMCP points of experiments/fig5_tradeoff.toml at 100 episodes (its TTC points
#   are not in the report); sweeps/fig6: experiments/fig6_density.toml at 100 episodes (its POMCP
#   points re-run here, its TTC points unchanged); sweeps/fig4 (TTC only) unchanged. A sweep point's
#   seeds follow from the file's seed and the point's place in the grid, whatever --episodes/--points.
# * Unchanged, read from OLD_ROOT: tables/{ttc,random}-{left,right}, sweeps/fig4,
#   sweeps/fig6/policy=ttc,*. When one is missing the script says so and prints the commands that
#   recreate it (TTC and random do not use pomcp's streams) before it runs anything.
# The report goes to NEW_ROOT/RESULTS.md (figures in NEW_ROOT/results/), with the discussion of
# docs/results-discussion.md, whose figures are the old streams' until someone re-reads them.
# Not re-run here (figures quoted in the discussion's text, also POMCP on the old streams): Fig. 5
# pushed to costs 99.99-999.99 (seed 50), the density-0.01 probe and experiments/beyond_yielding.toml.
# Run time: about 40 min on the 2-core machine at load ~6 (docs/planner.md, "Speed", says how it was estimated).
set -euo pipefail

usage="usage: scripts/remeasure_reproduction.sh NEW_ROOT [OLD_ROOT]"
[[ $# -ge 1 && $# -le 2 ]] || { echo "$usage" >&2; exit 2; }
cd "$(dirname "$0")/.."
NEW=$(realpath -m "$1")
OLD=$(realpath -m "${2:-/tmp}")
PYTHON=${PYTHON:-.venv/bin/python}
WORKERS=${WORKERS:-2}
SAMPLE=${SAMPLE:-}
TABLE_SEED=2017
SCENARIOS=(left right)

intersect() { PYTHONPATH=$PWD "$PYTHON" -m cli.main "$@"; }
episodes() { echo "${SAMPLE:-$1}"; }  # the original count, or SAMPLE's
stamp() { echo "[$(date +%T), ${SECONDS}s] $*" >&2; }

unchanged_dirs() {
    for policy in random ttc; do
        for scenario in "${SCENARIOS[@]}"; do echo "$OLD/tables/$policy-$scenario"; done
    done
    echo "$OLD/sweeps/fig4"
    for density in 0.1 0.2 0.3 0.4 0.5 0.6 0.7 0.8 0.9; do echo "$OLD/sweeps/fig6/policy=ttc,world.density=$density"; done
}

recreate_commands() {
    for policy in random ttc; do
        for scenario in "${SCENARIOS[@]}"; do
            echo "  intersect run --policy $policy --scenario $scenario --episodes 1000 --seed $TABLE_SEED" \
                 "--out $OLD/tables/$policy-$scenario --workers $WORKERS"
        done
    done
    echo "  intersect sweep experiments/fig4_ttc_threshold.toml --episodes 200 --out $OLD/sweeps/fig4 --workers $WORKERS"
    echo "  intersect sweep experiments/fig6_density.toml --episodes 100 --points 'policy=ttc*'" \
         "--out $OLD/sweeps/fig6 --workers $WORKERS"
}

check_unchanged() {
    local missing=()
    while read -r dir; do [[ -f $dir/manifest.json || -f $dir/.sweep.json ]] || missing+=("$dir"); done < <(unchanged_dirs)
    if [[ ${#missing[@]} -gt 0 ]]; then
        echo "error: unchanged run directories missing under $OLD: ${missing[*]}" >&2
        echo "recreate them (pass OLD_ROOT, or run these; finish a stopped one with --resume):" >&2
        recreate_commands >&2
        exit 2
    fi
}

table_run() {  # scenario: tables/pomcp-<scenario>, a new run or the rest of it
    local dir=$NEW/tables/pomcp-$1 resume=()
    [[ -f $dir/manifest.json ]] && resume=(--resume)
    stamp "tables/pomcp-$1"
    intersect run --policy pomcp --scenario "$1" --episodes "$(episodes 1000)" --seed "$TABLE_SEED" \
        --out "$dir" --workers "$WORKERS" --no-rrd --quiet "${resume[@]}"
}

sweep_points() {  # experiment file, sweep name, episodes: its POMCP points
    local dir=$NEW/sweeps/$2 resume=()
    [[ -f $dir/.sweep.json ]] && resume=(--resume)
    stamp "sweeps/$2 (pomcp points)"
    intersect sweep "$1" --episodes "$(episodes "$3")" --points 'policy=pomcp*' --out "$dir" \
        --workers "$WORKERS" --no-rrd --quiet "${resume[@]}"
}

check_unchanged
mkdir -p "$NEW/tables" "$NEW/sweeps"
for scenario in "${SCENARIOS[@]}"; do table_run "$scenario"; done
sweep_points experiments/fig5_tradeoff.toml fig5 100
sweep_points experiments/fig6_density.toml fig6 100

stamp "report"
mapfile -t unchanged < <(unchanged_dirs)
intersect report "$NEW/tables/pomcp-left" "$NEW/tables/pomcp-right" "${unchanged[@]:0:4}" "$OLD/sweeps/fig4" \
    "$NEW/sweeps/fig5" "$NEW/sweeps/fig6" "${unchanged[@]:5}" --out "$NEW/RESULTS.md" \
    --discussion docs/results-discussion.md
stamp "done: $NEW/RESULTS.md (compare with docs/RESULTS.md, then update the discussion's figures)"
