# Alternating Goal, EBTL over the paper's threshold grid q (q = -1: guidance in every state), decay at
# 50% of training, 3 seeds, beside no transfer (paper Fig. 3a at one decay; docs/results.md's q table).
# The full q x decay grid with 5 seeds is alt_goal_grid.yaml (it reuses these runs). 28 runs, ~5.6M
# env steps: ~20 min on 2 cores.
name: alt-goal-q
recipe: ../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none], seed: [0, 1, 2]}
  - {transfer.method: [ebtl], transfer.ebtl.q: [-1, 0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9], seed: [0, 1, 2]}
