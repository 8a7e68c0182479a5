#!/usr/bin/env bash
# Issue 25's Overcooked pages, each from its studies on one database: the studies first (finished runs
# are skipped, stopped ones resume), then the page. The studies share one database, so the energy page
# finds the quarter study's plain-teacher runs and the auto page the quarter study's fixed-q runs.
# Cost from empty: ~535M env steps (the auto study shares the quarter study's teacher), ~42 h of one core
# here at 3,100-3,700 Overcooked steps/s per job, about half that with JOBS=2 on two free cores
# (`ebtl study run FILE --dry-run --db DB` gives each study's own estimate); a page takes under a minute.
#   studies/overcooked/rebuild_reports.sh [DB] [JOBS]    DB default sqlite:///runs/overcooked.db, JOBS 1
#   studies/overcooked/rebuild_reports.sh --dry-run [DB] what each study still has to train, nothing run
set -euo pipefail
cd "$(dirname "$0")/../.."
DRY=0
if [ "${1:-}" = "--dry-run" ]; then DRY=1; shift; fi
DB="${1:-sqlite:///runs/overcooked.db}"
JOBS="${2:-1}"
mkdir -p runs
S=studies/overcooked
QUARTER="$S/simple_recipe_1to3_quarter.yaml $S/simple_recipe_2to3_quarter.yaml $S/simple_layout_2to2_quarter.yaml $S/ring_recipe_1to3_quarter.yaml"
# report directory = the studies its page is built from
PAGES=(
  "overcooked/simple_recipe_1to3_quarter:$S/simple_recipe_1to3_quarter.yaml"
  # C7 with the energy-regularised teacher: the paper's (12, 14) margins and a gap (14, 12), beside the plain one
  "overcooked/simple_recipe_1to3_energy:$S/simple_recipe_1to3_quarter.yaml $S/simple_recipe_1to3_quarter_energy.yaml $S/simple_recipe_1to3_quarter_energy_gap.yaml"
  # C8 alone (the Ring quarter study's AA and EBTL runs, which the quarter page then finds trained)
  "overcooked/ring_recipe_1to3_c8:$S/ring_recipe_1to3_c8.yaml"
  # the Ring Room's Recipe 1->3 with all six methods (C6 for a Ring setup), a page that fits one session
  "overcooked/ring_recipe_1to3_quarter:$S/ring_recipe_1to3_quarter.yaml"
  # the Simple Room's Recipe 2->3 with all six methods and the paper's 19,008,000-step Recipe (OT) teacher
  "overcooked/simple_recipe_2to3_quarter:$S/simple_recipe_2to3_quarter.yaml"
  # Figs. 6-7 and C6-C8 over the four setups at a quarter of the paper's horizons
  "overcooked/quarter:$QUARTER"
  "auto/overcooked_simple_1to3:studies/auto/overcooked_simple_1to3_auto.yaml $S/simple_recipe_1to3_quarter.yaml"
)
export OMP_NUM_THREADS=1
if [ "$DRY" = 1 ]; then   # each study once, its summary line (shared runs count in every study that lists them)
  for page in "${PAGES[@]}"; do printf '%s\n' ${page#*:}; done | awk '!seen[$0]++' | while read -r f; do
    ebtl study run "$f" --db "$DB" --dry-run | grep '^study '
  done
  exit 0
fi
for page in "${PAGES[@]}"; do
  dir="${page%%:*}"; files="${page#*:}"
  for f in $files; do ebtl study run "$f" --db "$DB" --jobs "$JOBS"; done
  # shellcheck disable=SC2086  # files is a list of study paths
  ebtl report paper $files --out "docs/report/$dir" --db "$DB"
done
