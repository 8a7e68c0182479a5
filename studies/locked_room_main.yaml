# Locked Room, all six methods at the paper's 1M steps, 3 seeds, plain teacher (seed 0, 800K steps;
# paper Fig. 4b; docs/results.md's table), plus AA and EBTL with the energy-regularised teacher (Fig. 5a).
# 26 runs, ~25M env steps: ~1.5 h on 2 cores. The 10-seed version is locked_room_main10.yaml (it
# reuses these runs).
name: locked-room-main
recipe: ../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl], seed: [0, 1, 2]}
  - {transfer.method: [aa, ebtl], seed: [0, 1, 2], teacher.energy.regularize: [true]}
