# Locked Room teachers over seeds (issue 12, measurement 1; claim C2): 3 plain and 3
# energy-regularised teachers (lambda 0.1, margins (10, 15)), 800K steps each; seed 0 of each is the
# teacher of locked_room_main. 6 runs, ~4.8M env steps: ~25 min on 2 cores.
name: locked-room-teachers
recipe: ../recipes/minigrid/locked_room/teacher.yaml
grids:
  - {energy.regularize: [false, true], seed: [0, 1, 2]}
