# The Recipe + Layout (OT) teacher of the Ring Room trained with the energy loss L_RL + lambda L_energy,
# margins (m_in, m_out) = (12, 14) (appendix A.1.2; _shared.yaml). lambda is not given by the paper.
extends: teacher_rl_ot.yaml
name: overcooked-ring-RL-OT-teacher-energy
energy:
  regularize: true
  weight: 0.1
