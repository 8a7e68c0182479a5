# Alternating Goal energy teachers whose margins leave a gap (m_in > m_out: familiar states pushed
# above m_in, unfamiliar ones below m_out), (m_in, m_out) = (12, 8) and (10, 5), beside the paper's
# (10, 15), x energy weight lambda 0.1 and 0.01 x 3 teacher seeds, each with an EBTL student of the
# same seed (q 0.2 of the recipe). Then `ebtl report sensitivity --study studies/ablations/energy_margins_gap.yaml`
# and `ebtl report compare --study studies/ablations/energy_margins_gap.yaml`.
# 36 runs (18 teachers + 18 students), ~7.2M env steps, 4 of them reused: ~50 min on 2 cores (energy
# teachers train at about 60% of a plain teacher's speed).
#   ebtl study run studies/ablations/energy_margins_gap.yaml --jobs 2
name: energy-margins-gap
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
# teacher.yaml with `set` (not teacher_energy.yaml, whose other `name` is part of the recipe hash): the
# (10, 15), lambda 0.1 cell is then alt_goal_teachers' energy teachers, reused, and its seed-0 student
# alt_goal_main's EBTL student of the energy teacher
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, set: {energy.regularize: true}}
grids:   # one grid per seed: each student is guided by the teacher of its own seed
  - {transfer.method: [ebtl],
     margins: &margins [{teacher.energy.m_in: 12, teacher.energy.m_out: 8},
                        {teacher.energy.m_in: 10, teacher.energy.m_out: 5},
                        {teacher.energy.m_in: 10, teacher.energy.m_out: 15}],
     teacher.energy.weight: &weights [0.1, 0.01], teacher.seed: [0], seed: [0]}
  - {transfer.method: [ebtl], margins: *margins, teacher.energy.weight: *weights, teacher.seed: [1], seed: [1]}
  - {transfer.method: [ebtl], margins: *margins, teacher.energy.weight: *weights, teacher.seed: [2], seed: [2]}
