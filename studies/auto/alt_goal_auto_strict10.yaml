# Issue 29, a follow-up chosen AFTER reading alt_goal_auto10: there the plain teacher's scores had a
# separation D of 2.2-2.5 per run (AUROC ~0.6: barely separating), above the gate's conventional bar
# of 2, so EBTL-auto guided and fell below no transfer; the gap-margin teacher's D was 3.7-4.8. This
# study raises the bar to D >= 3 (transfer.ebtl_auto.min_separation) and tests it on FRESH seeds 10-19,
# beside no transfer and the best fixed-q cell of each teacher on the same seeds, so the bar is not
# judged on the runs it was read from. 60 runs (both teachers reused from alt_goal_auto10 on the same
# database), 12M env steps: ~1-1.5 h of one core here.
name: alt-goal-auto-strict10
recipe: ../../recipes/minigrid/alt_goal/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/alt_goal/teacher.yaml, seed: 0}
grids:
  - {seed: &seeds [10, 11, 12, 13, 14, 15, 16, 17, 18, 19], transfer.method: [none]}
  - {seed: *seeds, transfer.method: [ebtl], transfer.ebtl.q: [0.7], transfer.ebtl.decay_fraction: [0.25]}
  - {seed: *seeds, transfer.method: [ebtl_auto], transfer.ebtl_auto.decay_fraction: [0.25], transfer.ebtl_auto.min_separation: [3.0]}
  - {seed: *seeds, transfer.method: [none, ebtl], transfer.ebtl.q: [0.2],
     teacher.energy.regularize: [true], teacher.energy.m_in: [10], teacher.energy.m_out: [5], teacher.energy.weight: [0.01]}
  - {seed: *seeds, transfer.method: [ebtl_auto], transfer.ebtl_auto.min_separation: [3.0],
     teacher.energy.regularize: [true], teacher.energy.m_in: [10], teacher.energy.m_out: [5], teacher.energy.weight: [0.01]}
