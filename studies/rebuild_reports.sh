#!/usr/bin/env bash
# Rebuild every committed report under docs/report/ from an empty (or partly filled) database: each
# study, then its page. Studies share runs by configuration on one database, so the ~277M env steps the
# studies list add up to ~210M distinct ones, and the three reruns issue 26 asks for (Locked Room's
# energy-teacher baselines and low q at 10 seeds, unfrozen fine-tuning at 10 seeds; their pages are new)
# add ~100M: ~310M, ~25-40 h of one core here (2,100-3,500 MiniGrid steps/s), about half that with
# --jobs 2 on two free cores; the four EBTL-auto pages (issue 29) add ~86M listed env steps, fewer
# distinct (their no-transfer, fixed-q and teacher runs are shared). Resumable: run it again and every
# finished run is skipped, a stopped one resumes (`ebtl study status FILE --db DB` shows where each stands).
#   studies/rebuild_reports.sh [DB] [JOBS]      DB default sqlite:///runs/reports.db, JOBS default 1
#   studies/rebuild_reports.sh --dry-run [DB]   what each study still has to train, nothing run or written
set -euo pipefail
cd "$(dirname "$0")/.."
DRY=0
if [ "${1:-}" = "--dry-run" ]; then DRY=1; shift; fi
DB="${1:-sqlite:///runs/reports.db}"
JOBS="${2:-1}"
mkdir -p runs
# report directory = the studies its page is built from (the first one names it), then any flags of
# its `ebtl report paper` (--pool-teacher-seeds: student seed s has teacher seed s); supersets first,
# so the smaller studies find their runs already trained
PAGES=(
  "alt_goal_main_10seeds:studies/alt_goal_main_10seeds.yaml"
  "alt_goal_main:studies/alt_goal_main.yaml"
  "alt_goal_teachers:studies/alt_goal_teachers.yaml"
  "alt_goal_grid:studies/alt_goal_grid.yaml"
  "alt_goal_q:studies/alt_goal_q.yaml"
  "alt_goal_grid_confirm:studies/alt_goal_grid_confirm.yaml"
  "locked_room_main10:studies/locked_room_main10.yaml studies/locked_room_energy_baselines10.yaml"
  "locked_room_q10:studies/locked_room_q10.yaml studies/locked_room_q10_low.yaml"
  "locked_room_main:studies/locked_room_main.yaml"
  "locked_room_teachers:studies/locked_room_teachers.yaml"
  "locked_room_q:studies/locked_room_q.yaml"
  "energy_margins:studies/energy_margins.yaml"
  "ablations/alt_goal_5x5:studies/ablations/alt_goal_5x5.yaml"
  "ablations/alt_goal_arch:studies/ablations/alt_goal_arch.yaml"
  "ablations/alt_goal_energy_towers:studies/ablations/alt_goal_energy_towers.yaml studies/ablations/alt_goal_arch.yaml --pool-teacher-seeds"
  "ablations/alt_goal_finetune_unfrozen:studies/ablations/alt_goal_finetune_unfrozen.yaml"
  "ablations/alt_goal_finetune_unfrozen10:studies/ablations/alt_goal_finetune_unfrozen10.yaml"
  "ablations/alt_goal_greedy_eval:studies/ablations/alt_goal_greedy_eval.yaml"
  "ablations/alt_goal_minigrid_reward:studies/ablations/alt_goal_minigrid_reward.yaml"
  "ablations/alt_goal_q_gap_teacher:studies/ablations/alt_goal_q_gap_teacher.yaml --pool-teacher-seeds"
  "ablations/energy_margins_gap:studies/ablations/energy_margins_gap.yaml --pool-teacher-seeds"
  "ablations/locked_room_margins_gap:studies/ablations/locked_room_margins_gap.yaml studies/locked_room_main.yaml"
  "auto/alt_goal_auto10:studies/auto/alt_goal_auto10.yaml"
  "auto/alt_goal_auto_strict10:studies/auto/alt_goal_auto_strict10.yaml"
  "auto/locked_room_auto10:studies/auto/locked_room_auto10.yaml"
  "auto/locked_room_auto_strict10:studies/auto/locked_room_auto_strict10.yaml"
)
export OMP_NUM_THREADS=1
if [ "$DRY" = 1 ]; then   # each study once, its summary line (shared runs count in every study that lists them)
  for page in "${PAGES[@]}"; do printf '%s\n' ${page#*:}; done | grep -v '^--' | awk '!seen[$0]++' | while read -r f; do
    ebtl study run "$f" --db "$DB" --dry-run | grep '^study '
  done
  exit 0
fi
for page in "${PAGES[@]}"; do
  dir="${page%%:*}"; files="${page#*:}"
  for f in $files; do case "$f" in --*) ;; *) ebtl study run "$f" --db "$DB" --jobs "$JOBS" ;; esac; done
  # shellcheck disable=SC2086  # files is a list of study paths
  ebtl report paper $files --out "docs/report/$dir" --db "$DB"
done
