# The Alternating Goal teacher trained with the energy loss L_RL + lambda L_energy, margins (10, 15).
extends: teacher.yaml
name: alt_goal-teacher-energy
energy:
  regularize: true
  weight: 0.1
