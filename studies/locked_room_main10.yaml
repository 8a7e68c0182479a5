# Locked Room, all six methods at the paper's 1M steps, 10 seeds (paper Fig. 4b), plain teacher
# (seed 0, 800K steps), and AA / EBTL with the energy teacher. 82 runs, ~82M env steps: ~7 h on 2 cores;
# a study resumes across sessions.
name: locked-room-main10
recipe: ../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
# Seed-major (seed is the first axis): a study stopped part way has every method at the same seeds.
  - {seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [none, aa, finetune, ksrl, jsrl, ebtl]}
# AA and EBTL with the energy-regularised teacher (seed 0, lambda 0.1, (10, 15)), 10 seeds (paper Fig. 5a,
# claim C4); seeds 0-2 are locked_room_main's. After the plain rows (seed-major within).
  - {seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [aa, ebtl], teacher.energy.regularize: [true]}
