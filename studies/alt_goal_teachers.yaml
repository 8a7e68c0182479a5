# Alternating Goal teachers over seeds (issue 12, measurement 1; claim C2): 3 plain and 3
# energy-regularised teachers (lambda 0.1, margins (10, 15)), 200K steps each; `ebtl report teachers`
# gives their source success and the AUROC of phi on labelled target states. Seed 0 of each is the
# teacher of alt_goal_main. 6 runs, ~1.2M env steps: ~5 min on 2 cores.
name: alt-goal-teachers
recipe: ../recipes/minigrid/alt_goal/teacher.yaml
grids:
  - {energy.regularize: [false, true], seed: [0, 1, 2]}
