# Alternating Goal, EBTL over q with an energy teacher that separates (claim C3's mechanism): margins
# with a gap (m_in, m_out) = (10, 5), lambda 0.01 (recipes/minigrid/alt_goal/teacher_energy_gap.yaml's
# energy, AUROC ~1.00 on its OOD set), 3 teacher seeds, student seed s guided by teacher seed s; decay
# at 50%, beside no transfer. With the plain teacher (alt_goal_q.yaml) AUC rises with q to no
# transfer's level with no detectable fall (3 seeds): does a teacher whose energy tells familiar from unfamiliar states
# give the paper's mountain? The teachers and the q = 0.2 students are energy_margins_gap's (reused).
# q = 0 differs from q = -1 here: tau is then the lowest source score, and unfamiliar target states
# score below it. No transfer is trained again (its identity names the teacher, though it ignores it).
# 24 runs (3 teachers + 21 students), ~4.8M env steps, 18 of them new (3.6M, ~25 min on 2 cores).
#   ebtl study run studies/ablations/alt_goal_q_gap_teacher.yaml --jobs 2
name: alt-goal-q-gap-teacher
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
# teacher.yaml with `set` (not teacher_energy_gap.yaml, whose other `name` is part of the recipe
# hash), so that energy_margins_gap's teachers are reused
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml,
          set: {energy.regularize: true, energy.m_in: 10, energy.m_out: 5, energy.weight: 0.01}}
grids:   # one grid per seed: each student is guided by the teacher of its own seed
  - {transfer.method: [none], seed: [0, 1, 2]}
  - {transfer.method: [ebtl], transfer.ebtl.q: &q [-1, 0.0, 0.2, 0.5, 0.7, 0.9], teacher.seed: [0], seed: [0]}
  - {transfer.method: [ebtl], transfer.ebtl.q: *q, teacher.seed: [1], seed: [1]}
  - {transfer.method: [ebtl], transfer.ebtl.q: *q, teacher.seed: [2], seed: [2]}
