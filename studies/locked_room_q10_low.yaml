# Locked Room, EBTL at the low thresholds q = 0, 0.1, 0.3 that locked_room_q / locked_room_q10 leave out
# (the paper's claim is phrased "q > 0.1", so the low end of the sweep decides it), decay at 50%, plain
# teacher (seed 0, 800K steps), 10 seeds, 1M steps, beside no transfer (locked_room_main10's runs,
# reused). With locked_room_q10 it makes the 10-seed sweep q in {-1, 0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9}.
# 41 runs (1 teacher + 40 students), 30 new (~30M env steps): ~2 h 40 min on 2 cores.
#   ebtl study run studies/locked_room_q10_low.yaml --jobs 2
#   ebtl report paper studies/locked_room_q10.yaml studies/locked_room_q10_low.yaml --out docs/report/locked_room_q10
name: locked-room-q10-low
recipe: ../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
  - {transfer.method: [none], seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}   # locked_room_main10's runs
  - {transfer.method: [ebtl], transfer.ebtl.q: [0.0, 0.1, 0.3], seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}
