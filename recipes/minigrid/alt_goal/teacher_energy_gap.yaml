# The Alternating Goal teacher with an energy loss that separates: margins with a gap, (m_in, m_out)
# = (10, 5), and lambda 0.01. The paper's (10, 15) leave a band, phi in [10, 15], where its loss is
# zero, and on this task do not separate (AUROC 0.51-0.58 on the OOD sets); these give AUROC 0.996
# [0.995, 0.998] and keep 0.97 [0.91, 1.00] source success (docs/results.md, "Ablation: energy
# margins with a gap"; 3 seeds).
extends: teacher.yaml
name: alt_goal-teacher-energy-gap
energy:
  regularize: true
  weight: 0.01
  m_in: 10
  m_out: 5
