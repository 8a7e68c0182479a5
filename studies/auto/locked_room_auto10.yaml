# Issue 29: EBTL without q (ebtl_auto) against the best fixed-q EBTL cell and no transfer on Locked Room,
# plain teacher (seed 0, 800K steps), 10 seeds. The best fixed q over locked_room_q (5 seeds, decay 50%)
# is q = 0.5 (AUC 0.35 [0.18, 0.53]); no teacher separates there (AUROC ~0.50), so the expected answer
# is that the gate stays shut (ebtl_auto = no transfer) where EBTL with q = 0.5 is action advising
# with less advice. 31 runs (1 teacher), ~30.8M env steps: ~2.5 h of one core here.
name: locked-room-auto10
recipe: ../../recipes/minigrid/locked_room/transfer.yaml
teacher: {recipe: ../../recipes/minigrid/locked_room/teacher.yaml, seed: 0}
grids:
  - {seed: &seeds [0, 1, 2, 3, 4, 5, 6, 7, 8, 9], transfer.method: [none, ebtl_auto]}
  - {seed: *seeds, transfer.method: [ebtl], transfer.ebtl.q: [0.5]}
