# What every Overcooked teacher shares (appendix A.1.2 "Teacher Training": standard PPO on the source
# task with the shared hyperparameters). The per-layout LR comes from simple/ or ring/_layout.yaml.
kind: teacher
train:
  # Teachers' own per-step rows (their phi, actions, rewards) are not used by any analysis (the
  # teacher's energy distribution is the `energy_scores` table written at the end) and would be a
  # row per env step (~40 bytes each, ~0.4 GB for a 9M-step teacher): off. Turn on with
  # --set train.record_steps=true.
  record_steps: false
  # Checkpoints every 1M steps land on the first 9,600-step batch boundary past each million
  # (e.g. 9,004,800, 10,003,200, 19,008,000: the paper's selected checkpoints look like exactly that).
  checkpoint_every: 1000000
energy:
  regularize: false
