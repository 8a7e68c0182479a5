# Issue 29: does the stricter bar carry over? The bar D >= 3 (transfer.ebtl_auto.min_separation) was
# chosen from Alternating Goal's runs (alt_goal_auto10), never from Locked Room's, so Locked Room's seeds
# 0-9 test it honestly. Here the D >= 2 gate opened (D 2.4 per run though the AUROC is ~0.54) and
# guidance paid (EBTL-auto +0.46 AUC over no transfer, within q = 0.5's interval): does D >= 3 shut the
# gate and lose that? The same seeds, teacher, no transfer and q = 0.5 as locked_room_auto10 (reused on
# the same database): 31 runs (1 teacher), 10 new, 10M env steps: ~40 min on 2 cores here.
name: locked-room-auto-strict10
recipe: ../../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
  - {seed: &seeds [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [none]}
  - {seed: *seeds, transfer.method: [ebtl], transfer.ebtl.q: [0.5]}
  - {seed: *seeds, transfer.method: [ebtl_auto], transfer.ebtl_auto.min_separation: [3.0]}
