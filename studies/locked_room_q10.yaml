# Locked Room, EBTL over q (paper Fig. 4a), decay at 50%, 10 seeds, beside no transfer: locked_room_q.yaml
# at 10 seeds, which 5 did not resolve (every interval overlapped). 61 runs (1 teacher + 60 students),
# ~61M env steps; 20 runs (~20M steps, ~1 h 45 min on 2 cores) beyond locked_room_q and locked_room_main10.
name: locked-room-q10
recipe: ../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none], seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}   # locked_room_main10's runs
  - {transfer.method: [ebtl], transfer.ebtl.q: [-1, 0.2, 0.5, 0.7, 0.9], seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
