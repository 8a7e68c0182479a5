"""The PPO update's pieces against hand computations: GAE with time-limit bootstrapping, and the
importance ratio of eq. 3 on a mixed student/teacher batch."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ebtl_core.nets import build_actor_critic, masked_log_probs
from ebtl_core.ppo import build_loss, gae, ppo_update
from tensordict import TensorDict

CFG = SimpleNamespace(gamma=0.9, gae_lambda=0.8, clip_epsilon=0.2, vf_clip=10.0, vf_coef=0.5, entropy_coef=0.01,
                      normalize_advantage=False, epochs=1, minibatch_size=8, max_grad_norm=None)


def test_gae_matches_hand_recursion_with_truncation_and_termination():
    T, g, lam = 4, CFG.gamma, CFG.gae_lambda
    value = torch.tensor([[0.5], [0.4], [0.3], [0.2]])
    next_value = torch.tensor([[0.4], [9.0], [0.2], [0.1]])     # step 1 truncated: bootstraps V(final)=9
    reward = torch.tensor([[0.0], [0.0], [1.0], [0.0]])
    done = torch.tensor([[False], [True], [True], [False]])
    terminated = torch.tensor([[False], [False], [True], [False]])
    adv, target = gae(CFG, value, next_value, reward, done, terminated)
    expected = np.zeros(T)
    last = 0.0
    for t in reversed(range(T)):
        nv = 0.0 if terminated[t, 0] else next_value[t, 0].item()
        delta = reward[t, 0].item() + g * nv - value[t, 0].item()
        last = delta + (0.0 if done[t, 0] else g * lam * last)
        expected[t] = last
    assert adv[:, 0].numpy() == pytest.approx(expected, rel=1e-5)
    assert target[:, 0].numpy() == pytest.approx(expected + value[:, 0].numpy(), rel=1e-5)


def test_ratio_is_student_over_behaviour_on_mixed_batch():
    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    loss = build_loss(net, CFG)
    B = 8
    obs = torch.randint(0, 6, (B, 9, 9, 3), dtype=torch.uint8)
    mask = torch.ones(B, 7, dtype=torch.bool)
    mask[:, 4] = False
    action = torch.tensor([0, 1, 2, 3, 5, 6, 0, 2])
    guided = torch.tensor([False, True, False, True, True, False, False, True])
    with torch.no_grad():
        logits, value = net(obs)
        s_logp = masked_log_probs(logits, mask).gather(-1, action[:, None]).squeeze(-1)
    teacher_logp = torch.log(torch.tensor([0.9, 0.7, 0.5, 0.3, 0.2, 0.1, 0.6, 0.8]))
    # the "old" student policy differs from the current one on student steps: shift by a known amount
    old_s_logp = s_logp - 0.1
    behaviour = torch.where(guided, teacher_logp, old_s_logp)
    adv = torch.tensor([1.0, -1.0, 2.0, 0.5, -0.5, 1.5, -2.0, 1.0])
    td = TensorDict({"observation": obs, "action_mask": mask, "action": action, "action_log_prob": behaviour,
                     "advantage": adv[:, None], "value_target": value[:, None], "state_value": value[:, None]}, batch_size=[B])
    out = loss(td)
    # hand computation of eq. 3: r = pi_S / pi_old on student steps, pi_S / pi_T on teacher steps
    r = torch.where(guided, s_logp.exp() / teacher_logp.exp(), s_logp.exp() / old_s_logp.exp())
    clipped = r.clamp(1 - CFG.clip_epsilon, 1 + CFG.clip_epsilon)
    expected = -torch.minimum(r * adv, clipped * adv)
    assert out["loss_objective"].detach().numpy() == pytest.approx(expected.numpy(), rel=1e-4, abs=1e-6)


def test_value_loss_is_weighted_per_sample():
    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    loss = build_loss(net, CFG)
    B = 8
    obs = torch.randint(0, 6, (B, 9, 9, 3), dtype=torch.uint8)
    with torch.no_grad():
        logits, value = net(obs)
    mask = torch.ones(B, 7, dtype=torch.bool)
    action = torch.zeros(B, dtype=torch.long)
    logp = masked_log_probs(logits, mask)[:, 0]
    batch = {"observation": obs, "action_mask": mask, "action": action, "action_log_prob": logp,
             "advantage": torch.zeros(B), "value_target": value + 1.0, "state_value": value,
             "value_weight": torch.zeros(B)}
    # zero weights: the critic gets no gradient from the value loss
    before = [p.clone() for p in net.value_head.parameters()]
    opt = torch.optim.SGD(net.parameters(), lr=0.1)
    stats = ppo_update(loss, opt, net, batch, CFG, torch.Generator().manual_seed(0))
    assert stats.loss_critic == 0.0
    assert all(torch.equal(a, b) for a, b in zip(before, net.value_head.parameters()))
    batch["value_weight"] = torch.ones(B)
    stats = ppo_update(loss, opt, net, batch, CFG, torch.Generator().manual_seed(0))
    assert stats.loss_critic == pytest.approx(CFG.vf_coef * 1.0, rel=1e-4)  # (V - (V+1))^2 = 1
    assert not all(torch.equal(a, b) for a, b in zip(before, net.value_head.parameters()))
