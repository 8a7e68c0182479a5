# The sensitivity table (paper appendix): energy-regularised Locked Room teachers over the paper's six
# (m_in, m_out) pairs x 3 seeds; then `ebtl report sensitivity --study studies/energy_margins.yaml`.
# 18 teacher runs of 800K steps, ~14M env steps. Built on teacher.yaml with `set` so that the (10, 15)
# cell is the same configuration as locked_room_teachers' energy teachers and reuses those three runs
# (teacher_energy.yaml would do as well since schema revision 0004: a recipe's name is not identity).
name: energy-margins
recipe: ../recipes/minigrid/locked_room/teacher.yaml
set: {energy.regularize: true, energy.weight: 0.1}
grids:
  - margins:
      - {energy.m_in: 10, energy.m_out: 15}
      - {energy.m_in: 5, energy.m_out: 10}
      - {energy.m_in: 15, energy.m_out: 20}
      - {energy.m_in: 10, energy.m_out: 10}
      - {energy.m_in: 15, energy.m_out: 15}
      - {energy.m_in: 12, energy.m_out: 14}
    seed: [0, 1, 2]
