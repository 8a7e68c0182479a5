# Alternating Goal, EBTL over the energy threshold q (q = -1: guidance in every state) x the decay
# schedule (delta reaches 0 at 25/50/75/100% of training), 5 seeds, beside the no-transfer baseline
# (paper Fig. 3a). 166 runs (1 teacher + 165 students), ~33M env steps (~27M not shared with
# alt_goal_main / alt_goal_q): ~2.5 h on 2 cores. Seed-major (seed is the first axis): a study stopped
# part way has every (q, decay) cell at the same seeds.
name: alt-goal-grid
recipe: ../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {seed: [0, 1, 2, 3, 4], transfer.method: [none]}
  - {seed: [0, 1, 2, 3, 4], transfer.method: [ebtl], transfer.ebtl.q: [-1, 0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9],
     transfer.ebtl.decay_fraction: [0.25, 0.5, 0.75, 1.0]}
