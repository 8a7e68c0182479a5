# Alternating Goal: the q x decay grid's best cell (q = 0.7, guidance ending at 25% of training; chosen
# after the fact from 28 cells at seeds 0-4, studies/alt_goal_grid.yaml) retrained on 10 fresh seeds, 5-14,
# beside no transfer at the same seeds: a test of the selection that the seeds it was chosen on cannot
# bias. 21 runs (1 teacher + 20 students; no transfer's seeds 5-9 are alt_goal_main10's), ~3M new env
# steps: ~18 min on 2 cores.
name: alt-goal-grid-confirm
recipe: ../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {seed: [5, 6, 7, 8, 9, 10, 11, 12, 13, 14], transfer.method: [none]}
  - {seed: [5, 6, 7, 8, 9, 10, 11, 12, 13, 14], transfer.method: [ebtl], transfer.ebtl.q: [0.7], transfer.ebtl.decay_fraction: [0.25]}
