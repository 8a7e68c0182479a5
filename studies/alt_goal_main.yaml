# Alternating Goal, all six methods, the paper's 200K steps, 3 seeds (docs/results.md's tables), with
# the plain and the energy-regularised teacher (seed 0 each, trained first if the database lacks
# them; paper Fig. 3b / 5a). 38 runs, ~7.6M env steps: ~30 min on 2 cores.
#   ebtl study run studies/alt_goal_main.yaml --jobs 2 && ebtl report paper studies/alt_goal_main.yaml --out DIR
name: alt-goal-main
recipe: ../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl], seed: [0, 1, 2],
     teacher.energy.regularize: [false, true]}
