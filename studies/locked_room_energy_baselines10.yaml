# Locked Room, the baselines with the energy-regularised teacher (seed 0, lambda 0.1, margins (10, 15),
# 800K steps), 10 seeds, 1M steps: fine-tuning, kickstarting and JSRL, which locked_room_main10 ran with
# the plain teacher only, so that claim C4's "not the baselines" can be tested on Locked Room (today
# only AA ran with both teachers). No transfer, AA and EBTL with this teacher are locked_room_main10's
# runs, reused. 61 runs (1 teacher + 60 students), 30 new (~30M env steps): ~2 h 40 min on 2 cores.
#   ebtl study run studies/locked_room_energy_baselines10.yaml --jobs 2
#   ebtl report paper studies/locked_room_main10.yaml studies/locked_room_energy_baselines10.yaml --out docs/report/locked_room_main10
name: locked-room-energy-baselines10
recipe: ../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
  - {seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [none, aa, ebtl], teacher.energy.regularize: [true]}
  - {seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [finetune, ksrl, jsrl], teacher.energy.regularize: [true]}
