# Locked Room, all six methods at the paper's 1M steps, 10 seeds (paper Fig. 4b), plain teacher
# (seed 0, 800K steps). 61 runs, ~61M env steps: ~5 h on 2 cores; a study resumes across sessions.
name: locked-room-main10
recipe: ../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
# Seed-major (seed is the first axis): a study stopped part way has every method at the same seeds.
  - {seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl]}
