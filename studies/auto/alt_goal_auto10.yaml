# Issue 29: EBTL without q (ebtl_auto) against the best fixed-q EBTL cell and no transfer on Alternating
# Goal, 10 seeds, with two teachers:
# - the plain teacher (seed 0): the q x decay grid's best cell is q = 0.7 with guidance ending at 25%
#   (docs/results.md, "the grid's best cell on 10 fresh seeds"); ebtl_auto runs at that decay, so only
#   the threshold rule differs;
# - a gap-margin energy teacher (m_in, m_out) = (10, 5), lambda 0.01, seed 0 (separates: AUROC ~1.00 on
#   its OOD set), whose q sweep is level from q = 0.2 to 0.9 at decay 50% (alt_goal_q_gap_teacher).
# 62 runs (2 teachers), ~12.4M env steps: ~1 h of one core here (`--dry-run` for this machine's figure).
name: alt-goal-auto10
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {seed: &seeds [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [none]}
  - {seed: *seeds, transfer.method: [ebtl], transfer.ebtl.q: [0.7], transfer.ebtl.decay_fraction: [0.25]}
  - {seed: *seeds, transfer.method: [ebtl_auto], transfer.ebtl_auto.decay_fraction: [0.25]}
  - {seed: *seeds, transfer.method: [none, ebtl, ebtl_auto], transfer.ebtl.q: [0.2],
     teacher.energy.regularize: [true], teacher.energy.m_in: [10], teacher.energy.m_out: [5], teacher.energy.weight: [0.01]}
