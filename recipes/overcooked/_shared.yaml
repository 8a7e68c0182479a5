# Shared Overcooked settings: the paper's appendix table "Shared PPO hyperparameters across all
# Overcooked experiments" (teachers and students alike). Layout files (simple/_layout.yaml,
# ring/_layout.yaml) add the per-layout learning rate; each recipe adds its kitchen and shaping horizon.
env:
  family: overcooked
  num_envs: 24          # "Parallel envs"
  episode_length: 400   # overcooked-ai's horizon; episodes are truncated there
  cook_time: 20         # section 5.2: "after a 20-step wait"
  randomize_positions: true   # section 5.2: ingredient, pot and serving locations are randomised
model:
  # Figure 6b (not in our copy of the paper) is only described in words: "the dense layer input size
  # is set to 182 for Simple layouts and 257 for Ring layouts". Our reading: the observation is a flat
  # feature vector (ours is exactly 182 / 257 long, docs/overcooked.md) fed straight into dense layers,
  # no convolution; widths not given. `arch: mlp` is exactly that, but with station cells drawn at
  # every reset it did not learn to cook with the paper's PPO settings (Simple O: ~0 deliveries per
  # episode after 4.8M steps, policy entropy still 1.72 of a maximal 1.79; with fixed stations the same
  # net cooked ~9 soups per episode by 0.5M). `arch: overcooked` (ebtl_core/nets.py OvercookedTrunk) is
  # the same dense trunk with 29 parameter-free inputs added: each station's offset from the agent and
  # the faced cell (what overcooked-ai's featurisation gives its MLPs); the dense layer then takes
  # 182 + 29 = 211 (Simple) / 257 + 29 = 286 (Ring) inputs. It cooks ~4 correct soups per episode
  # after 1.4M steps (docs/overcooked.md "Training"). Widths: two 256-wide ReLU layers (RLlib's
  # default fcnet_hiddens; the table's hyperparameter names are RLlib's), then the 64-wide Tanh policy
  # and value heads every ebtl network has. Fine-tuning freezes the whole dense trunk.
  # --set model.arch=mlp gives the plain MLP on the 182 / 257 inputs.
  arch: overcooked
  trunk_hidden: [256, 256]
  hidden: 64
ppo:
  gamma: 0.99
  gae_lambda: 0.6
  clip_epsilon: 0.2
  vf_clip: 10.0
  vf_coef: 0.5
  entropy_coef: 0.1
  batch_size: 9600      # 400 steps x 24 envs: one update per episode of every copy
  minibatch_size: 1600
  epochs: 8             # "SGD iterations"
  normalize_advantage: false
  max_grad_norm: null   # RLlib's grad_clip default (none); the table gives none
  # "KL coeff 0.0" (no adaptive KL penalty) and "Reward clipping False" are ebtl's behaviour anyway.
train:
  # Evaluation = one 400-step episode in each of eval_episodes copies, the student acting alone.
  eval_every: 200000
  eval_episodes: 32
  checkpoint_every: 1000000
energy:
  m_in: 12.0            # appendix A.1.2: Overcooked margins (12, 14)
  m_out: 14.0
