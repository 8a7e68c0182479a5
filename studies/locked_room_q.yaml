# Locked Room, EBTL over q (paper Fig. 4a), decay at 50%, 5 seeds, beside no transfer. 31 runs, ~31M env
# steps (q = 0.2 and no transfer are locked_room_main10's runs; seeds 0-2 were the 3-seed study).
name: locked-room-q
recipe: ../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none], seed: [0, 1, 2, 3, 4]}   # the baseline of relative performance (locked_room_main10's runs)
  - {transfer.method: [ebtl], transfer.ebtl.q: [-1, 0.2, 0.5, 0.7, 0.9], seed: [0, 1, 2, 3, 4]}
