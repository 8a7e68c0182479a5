# Locked Room energy teachers whose margins leave a gap, (m_in, m_out) = (12, 8) and (10, 5), lambda
# 0.01 (on Alternating Goal these separate almost perfectly and keep the teacher's source success:
# ablations/energy_margins_gap.yaml), x 3 teacher seeds, each with an EBTL student (q 0.2 of the
# recipe) of its seed: does a separating teacher make EBTL the best method on Locked Room (C1, C2, C4)?
# Compare with locked_room_main's EBTL students (plain teacher 0.20, (10, 15) energy teacher 0.21 AUC).
# 12 runs (6 teachers + 6 students), ~10.8M env steps (teachers 800K, students 1M): ~1 h 20 min on 2 cores.
#   ebtl study run studies/ablations/locked_room_margins_gap.yaml --jobs 2
#   ebtl report paper studies/ablations/locked_room_margins_gap.yaml studies/locked_room_main.yaml --out OUT
name: locked-room-margins-gap
recipe: ../../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/locked_room/teacher.yaml, set: {energy.regularize: true, energy.weight: 0.01}}
grids:   # one grid per seed: each student is guided by the teacher of its own seed
  - {transfer.method: [ebtl], margins: &margins [{teacher.energy.m_in: 12, teacher.energy.m_out: 8},
                                                 {teacher.energy.m_in: 10, teacher.energy.m_out: 5}],
     teacher.seed: [0], seed: [0]}
  - {transfer.method: [ebtl], margins: *margins, teacher.seed: [1], seed: [1]}
  - {transfer.method: [ebtl], margins: *margins, teacher.seed: [2], seed: [2]}
