"""The PPO update's pieces against hand computations (GAE with time-limit bootstrapping, the
importance ratio of eq. 3 on a mixed student/teacher batch, the weighted value loss), and the lean
loss against the TorchRL ``ClipPPOLoss`` it replaces: the same values and gradients, bit for bit."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.modules import MaskedCategorical, ProbabilisticActor
from torchrl.objectives import ClipPPOLoss

from ebtl_core.methods.base import LossTerm
from ebtl_core.nets import build_actor_critic, masked_log_probs
from ebtl_core.ppo import PPOLoss, gae, make_optimizer, ppo_update, restore_optimizer

CFG = SimpleNamespace(gamma=0.9, gae_lambda=0.8, clip_epsilon=0.2, vf_clip=10.0, vf_coef=0.5, entropy_coef=0.01,
                      normalize_advantage=False, epochs=1, minibatch_size=8, max_grad_norm=None, lr=5e-4)
LOSS_KEYS = ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction", "kl_approx")


def cfg(**kw):
    return SimpleNamespace(**{**CFG.__dict__, **kw})


def reference_loss(net, cfg) -> ClipPPOLoss:
    """The ClipPPOLoss the runner used before the lean loss (one trunk feeding both heads; the critic
    reads the actor's "hidden" features), per-sample."""
    trunk = TensorDictModule(net.trunk, in_keys=["observation"], out_keys=["hidden"])
    actor = ProbabilisticActor(
        TensorDictSequential(trunk, TensorDictModule(net.policy_head, in_keys=["hidden"], out_keys=["logits"])),
        in_keys={"logits": "logits", "mask": "action_mask"}, out_keys=["action"],
        distribution_class=MaskedCategorical, return_log_prob=True)
    critic = TensorDictModule(net.value_head, in_keys=["hidden"], out_keys=["state_value"])
    loss = ClipPPOLoss(actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_coeff=cfg.entropy_coef,
                       critic_coeff=cfg.vf_coef, loss_critic_type="l2", normalize_advantage=cfg.normalize_advantage,
                       clip_value=cfg.vf_clip if cfg.vf_clip is not None else False, reduction="none", functional=False)
    loss.set_keys(sample_log_prob="action_log_prob")
    return loss


def reference_forward(loss: ClipPPOLoss, mb: dict) -> TensorDict:
    keys = ("observation", "action_mask", "action", "action_log_prob", "state_value", "value_target", "advantage")
    return loss(TensorDict({k: mb[k].unsqueeze(-1) if k in ("state_value", "value_target", "advantage") else mb[k]
                            for k in keys}, batch_size=[mb["action"].shape[0]]))


def reference_update(loss, optimizer, net, batch, cfg, generator, terms=(), global_step=0) -> dict:
    """The runner's update before the lean loss: ClipPPOLoss on TensorDict minibatches, a second
    student forward for the terms, statistics read per minibatch."""
    for term in terms:
        term.begin_update(global_step)
    want_logits = any(t.needs_student_logits() for t in terms)
    size, sums, count = batch["action"].shape[0], dict.fromkeys(LOSS_KEYS + ("loss_extra",), 0.0), 0
    for _ in range(cfg.epochs):
        perm = torch.randperm(size, generator=generator)
        for start in range(0, size, cfg.minibatch_size):
            idx = perm[start:start + cfg.minibatch_size]
            mb = {k: v[idx] for k, v in batch.items()}
            out = reference_forward(loss, mb)
            parts = {"loss_objective": out["loss_objective"].mean(),
                     "loss_critic": (mb["value_weight"] * out["loss_critic"]).mean(),
                     "loss_entropy": out["loss_entropy"].mean()}
            total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
            logits = net.logits(mb["observation"]) if want_logits else None
            extra = None
            for term in terms:
                part = term.extra_loss(logits, mb, global_step)
                if part is not None:
                    extra = part if extra is None else extra + part
            if extra is not None:
                total = total + extra
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            count += 1
            for k in ("loss_objective", "loss_critic", "loss_entropy"):
                sums[k] += parts[k].item()
            sums["loss_extra"] += extra.item() if extra is not None else 0.0
            for k in ("entropy", "clip_fraction", "kl_approx"):
                sums[k] += out[k].mean().item()
    return {k: v / count for k, v in sums.items()}


def random_batch(net, size: int, seed: int, masked: bool = True) -> dict[str, torch.Tensor]:
    """A batch as the rollout stores it, with behaviour log-probs off the current policy (so ratios
    get clipped) and targets far from the values (so the value clip binds at small vf_clip)."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randint(0, 6, (size, 9, 9, 3), dtype=torch.uint8, generator=g)
    mask = torch.rand(size, 7, generator=g) > 0.4 if masked else torch.ones(size, 7, dtype=torch.bool)
    mask[:, 2] = True
    with torch.no_grad():
        logits, value = net(obs)
        logp = masked_log_probs(logits, mask)
    action = torch.multinomial(logp.exp(), 1, generator=g).squeeze(-1)
    return {"observation": obs, "action_mask": mask, "action": action,
            "action_log_prob": logp.gather(-1, action[:, None]).squeeze(-1) + 0.4 * torch.randn(size, generator=g),
            "advantage": torch.randn(size, generator=g), "value_target": value + 5 * torch.randn(size, generator=g),
            "state_value": value + 2 * torch.randn(size, generator=g), "value_weight": torch.rand(size, generator=g) * 2,
            "teacher_logp": torch.log_softmax(torch.randn(size, 7, generator=g).masked_fill(~mask, -float("inf")), -1)}


def grads(net):
    return [p.grad.clone() if p.grad is not None else None for p in net.parameters()]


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
    mb = {"observation": obs, "action_mask": mask, "action": action, "action_log_prob": behaviour,
          "advantage": adv, "value_target": value, "state_value": value}
    out = PPOLoss(CFG)(net, mb)
    # hand computation of eq. 3: r = pi_S / pi_old on student steps, pi_S / pi_T on teacher steps
    r = torch.where(guided, s_logp.exp() / teacher_logp.exp(), s_logp.exp() / old_s_logp.exp())
    clipped = r.clamp(1 - CFG.clip_epsilon, 1 + CFG.clip_epsilon)
    expected = -torch.minimum(r * adv, clipped * adv)
    assert out["loss_objective"].detach().numpy() == pytest.approx(expected.numpy(), rel=1e-4, abs=1e-6)
    assert out["clip_fraction"].item() == pytest.approx((r != clipped).float().mean().item())


def test_value_loss_is_weighted_per_sample():
    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    loss = PPOLoss(CFG)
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


@pytest.mark.parametrize("vf_clip", [10.0, 0.5, None])
@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("entropy_coef", [0.01, 0.0])
@pytest.mark.parametrize("masked", [True, False])
def test_lean_loss_equals_clipppoloss_bit_for_bit(vf_clip, normalize, entropy_coef, masked):
    c = cfg(vf_clip=vf_clip, normalize_advantage=normalize, entropy_coef=entropy_coef)
    torch.manual_seed(3)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    ref, lean = reference_loss(net, c), PPOLoss(c)
    for seed in range(2):
        mb = random_batch(net, 64, seed, masked)
        r = reference_forward(ref, mb)
        o = lean(net, mb)
        for k in LOSS_KEYS:
            assert torch.equal(o[k].detach(), r[k].detach()), k
        w = mb["value_weight"]
        net.zero_grad()
        (r["loss_objective"].mean() + (w * r["loss_critic"]).mean() + r["loss_entropy"].mean()).backward()
        expected = grads(net)
        net.zero_grad()
        (o["loss_objective"].mean() + (w * o["loss_critic"]).mean() + o["loss_entropy"].mean()).backward()
        assert all(torch.equal(a, b) for a, b in zip(grads(net), expected))
    if vf_clip == 0.5:  # the value clip did bind, so the clipped branch was compared too
        assert reference_forward(ref, mb)["value_clip_fraction"].item() > 0


@pytest.mark.parametrize("arch,shape", [("mlp", (20,)), ("towers", (9, 9, 3))])
def test_lean_loss_equals_clipppoloss_on_other_networks(arch, shape):
    torch.manual_seed(4)
    net = build_actor_critic(arch, shape, 7)
    g = torch.Generator().manual_seed(1)
    B = 32
    obs = torch.randint(0, 6, (B, *shape), generator=g).to(torch.uint8 if arch == "towers" else torch.float32)
    mask = torch.rand(B, 7, generator=g) > 0.3
    mask[:, 0] = True
    with torch.no_grad():
        logits, value = net(obs)
    action = torch.multinomial(masked_log_probs(logits, mask).exp(), 1, generator=g).squeeze(-1)
    mb = {"observation": obs, "action_mask": mask, "action": action, "action_log_prob": torch.randn(B, generator=g) - 2,
          "advantage": torch.randn(B, generator=g), "value_target": torch.randn(B, generator=g), "state_value": value}
    r, o = reference_forward(reference_loss(net, CFG), mb), PPOLoss(CFG)(net, mb)
    for k in LOSS_KEYS:
        assert torch.equal(o[k].detach(), r[k].detach()), k
    net.zero_grad()
    (r["loss_objective"].sum() + r["loss_critic"].sum() + r["loss_entropy"].sum()).backward()
    expected = grads(net)
    net.zero_grad()
    (o["loss_objective"].sum() + o["loss_critic"].sum() + o["loss_entropy"].sum()).backward()
    assert all(torch.equal(a, b) for a, b in zip(grads(net), expected))


class StudentCrossEntropy(LossTerm):
    """A loss term on the student's logits that reads a batch key the loss itself does not."""

    def needs_student_logits(self) -> bool:
        return True

    def extra_loss(self, logits, minibatch, global_step):
        mask = minibatch["action_mask"]
        terms = torch.where(mask, minibatch["teacher_logp"].exp() * masked_log_probs(logits, mask), 0.0)
        return -0.3 * terms.sum(-1).mean()


def _twin_updates(c, terms, updates=3):
    """(ClipPPOLoss reference update stats, ppo_update stats, the two nets, ppo_update's forward count)
    over ``updates`` updates of twin grid_conv nets."""
    nets, opts = [], []
    for _ in range(2):
        torch.manual_seed(5)
        nets.append(build_actor_critic("grid_conv", (9, 9, 3), 7))
        opts.append(torch.optim.Adam(nets[-1].parameters(), lr=1e-3))  # single-tensor, the old optimizer
    forwards = []
    nets[1].policy_head.register_forward_hook(lambda *_: forwards.append(1))
    for update in range(updates):
        batch = random_batch(nets[0], 60, 10 + update)
        expected = reference_update(reference_loss(nets[0], c), opts[0], nets[0], batch, c,
                                    torch.Generator().manual_seed(update), terms)
        stats = ppo_update(PPOLoss(c), opts[1], nets[1], batch, c, torch.Generator().manual_seed(update), terms)
    return expected, stats, nets, len(forwards)


def test_lean_update_equals_clipppoloss_update():
    """Whole updates (2 epochs of shuffled minibatches, a partial last one, Adam): the same
    parameters, Adam state and statistics as the ClipPPOLoss update, bit for bit."""
    c = cfg(epochs=2, minibatch_size=24, normalize_advantage=True)
    expected, stats, nets, _ = _twin_updates(c, [])
    assert stats.as_dict() == expected
    assert all(torch.equal(a, b) for a, b in zip(nets[0].parameters(), nets[1].parameters()))


def test_a_term_on_the_students_logits_reads_the_losss_own_in_one_forward():
    """A term that needs the student's logits (kickstarting) gets the PPO loss's own: one forward
    per minibatch (the reference runs a second one for the term). The update then sums the trunk's
    gradient in one pass instead of two, so it matches the two-forward update to rounding only."""
    c = cfg(epochs=2, minibatch_size=24, normalize_advantage=True)
    seen = []

    class Check(StudentCrossEntropy):
        def extra_loss(self, logits, minibatch, global_step):
            seen.append(logits.requires_grad)
            return super().extra_loss(logits, minibatch, global_step)

    expected, stats, nets, forwards = _twin_updates(c, [Check()])
    assert forwards == 3 * 2 * 3                      # updates x epochs x minibatches (60 rows / 24)
    assert seen and all(seen)
    assert stats.loss_extra != 0.0
    assert stats.as_dict() == pytest.approx(expected, rel=1e-5, abs=1e-7)
    for a, b in zip(nets[0].parameters(), nets[1].parameters()):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-6)


def test_foreach_adam_steps_equal_single_tensor_adam():
    """make_optimizer's foreach Adam moves the parameters exactly as the single-tensor loop."""
    nets = []
    for _ in range(2):
        torch.manual_seed(6)
        nets.append(build_actor_critic("grid_conv", (9, 9, 3), 7))
    single = torch.optim.Adam(nets[0].parameters(), lr=CFG.lr, foreach=False)
    lean = make_optimizer(nets[1], CFG)
    assert lean.param_groups[0]["foreach"] is True
    c = cfg(epochs=2, minibatch_size=16)
    for update in range(4):
        batch = random_batch(nets[0], 48, update)
        for net, opt in zip(nets, (single, lean)):
            ppo_update(PPOLoss(c), opt, net, batch, c, torch.Generator().manual_seed(update))
    assert all(torch.equal(a, b) for a, b in zip(nets[0].parameters(), nets[1].parameters()))


def test_restored_optimizer_keeps_its_implementation():
    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    old = torch.optim.Adam(net.parameters(), lr=CFG.lr)  # as checkpoints before make_optimizer saved it
    ppo_update(PPOLoss(CFG), old, net, random_batch(net, 16, 0), CFG, torch.Generator().manual_seed(0))
    opt = make_optimizer(net, CFG)
    restore_optimizer(opt, old.state_dict())
    assert opt.param_groups[0]["foreach"] is True
    assert opt.state_dict()["state"][0]["step"] == old.state_dict()["state"][0]["step"]


def test_no_critic_term_when_vf_coef_is_zero():
    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    batch = random_batch(net, 16, 0)
    stats = ppo_update(PPOLoss(cfg(vf_coef=0.0)), torch.optim.SGD(net.parameters(), lr=0.1), net, batch, cfg(vf_coef=0.0),
                       torch.Generator().manual_seed(0))
    assert stats.loss_critic == 0.0
    assert all(p.grad is None for p in net.value_head.parameters())  # nothing reached the critic


def test_terms_read_any_batch_key_in_minibatch_order():
    """The minibatch a term sees holds the rows of the loss's minibatch for every batch key."""
    seen = []

    class Spy(LossTerm):
        def extra_loss(self, logits, minibatch, global_step):
            seen.append((minibatch["row"].clone(), minibatch["observation"][:, 0, 0, 0].clone(), set(minibatch)))
            return None

    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    batch = random_batch(net, 20, 0)
    batch["row"] = torch.arange(20)
    c = cfg(epochs=2, minibatch_size=8)
    ppo_update(PPOLoss(c), torch.optim.SGD(net.parameters(), lr=0.0), net, batch, c, torch.Generator().manual_seed(1), [Spy()])
    g = torch.Generator().manual_seed(1)
    perms = [torch.randperm(20, generator=g) for _ in range(2)]
    expected = [p[s:s + 8] for p in perms for s in (0, 8, 16)]
    assert len(seen) == 6
    for (rows, obs0, keys), idx in zip(seen, expected):
        assert torch.equal(rows, idx)
        assert torch.equal(obs0, batch["observation"][idx, 0, 0, 0])
        assert keys == set(batch)


def test_loss_from_given_outputs_equals_the_loss_with_its_own_forward():
    """PPOLoss.from_outputs (a population's per-member loss from its vmapped outputs) is the same
    computation as PPOLoss(net, mb): losses and gradients bit for bit."""
    torch.manual_seed(0)
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    B = 16
    obs = torch.randint(0, 6, (B, 9, 9, 3), dtype=torch.uint8)
    mask = torch.ones(B, 7, dtype=torch.bool)
    mask[:, 4] = False
    with torch.no_grad():
        logits, value = net(obs)
        logp = masked_log_probs(logits, mask)[:, 1] - 0.05
    mb = {"observation": obs, "action_mask": mask, "action": torch.ones(B, dtype=torch.long), "action_log_prob": logp,
          "advantage": torch.linspace(-1, 1, B), "value_target": value + 0.5, "state_value": value}
    loss = PPOLoss(CFG)
    grads = []
    for given in (False, True):
        net.zero_grad(set_to_none=True)
        out = loss.from_outputs(*net(obs), mb) if given else loss(net, mb)
        (out["loss_objective"].mean() + out["loss_critic"].mean() + out["loss_entropy"].mean()).backward()
        grads.append(([out[k].detach().clone() for k in ("loss_objective", "loss_critic", "loss_entropy")],
                      [p.grad.clone() for p in net.parameters()]))
    assert all(torch.equal(a, b) for a, b in zip(grads[0][0], grads[1][0]))
    assert all(torch.equal(a, b) for a, b in zip(grads[0][1], grads[1][1]))


def _overcooked_batch(net, size: int, seed: int) -> dict[str, torch.Tensor]:
    """A batch of real Simple Room observations (random play of the numpy engine) for ``net``."""
    from ebtl_core.envs.overcooked import OvercookedBatched, OvercookedConfig
    env = OvercookedBatched(OvercookedConfig(layout="simple", ingredients=["onion", "tomato", "fish"],
                                             recipes=["onion", "tomato"], shaping_horizon=0, num_envs=8), seed=seed)
    rng = np.random.default_rng(seed)
    obs = [env.reset()[0]]
    while len(obs) * 8 < size:
        obs.append(env.step(rng.integers(0, 6, 8))[0])
    obs = torch.as_tensor(np.concatenate(obs)[:size])
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(size, 6, dtype=torch.bool)
    with torch.no_grad():
        logits, value = net(obs)
        logp = masked_log_probs(logits, mask)
    action = torch.multinomial(logp.exp(), 1, generator=g).squeeze(-1)
    return {"observation": obs, "action_mask": mask, "action": action,
            "action_log_prob": logp.gather(-1, action[:, None]).squeeze(-1) + 0.4 * torch.randn(size, generator=g),
            "advantage": torch.randn(size, generator=g), "value_target": value + torch.randn(size, generator=g),
            "state_value": value, "value_weight": torch.ones(size)}


def test_overcooked_update_computes_its_features_once_and_the_energy_states_ride_in_one_forward():
    """The Overcooked network's 29 parameter-free features: once per update batch (and once per
    energy set), not per minibatch; the energy loss's ID and OOD states go through the minibatch's
    forward. Against the update with a forward per minibatch and the term's own two forwards (what
    a population's update still does): the same draws and the same statistics to rounding, the same
    parameters to rounding."""
    from ebtl_core.energy import EnergyRegularization
    from ebtl_core.nets import OvercookedTrunk
    from ebtl_core.ppo import epoch_minibatches, minibatch_loss
    from ebtl_core.states import StateRing

    c = cfg(epochs=2, minibatch_size=64, gamma=0.99)
    e = SimpleNamespace(in_frames=150, batch=16, temperature=1.0, m_in=12.0, m_out=14.0, weight=0.1)
    runs = []
    for batched in (True, False):
        torch.manual_seed(7)
        net = build_actor_critic("overcooked", (182,), 6)
        batch = _overcooked_batch(net, 160, 0)
        ring = StateRing(200, (182,), np.float32)
        ring.add(batch["observation"].numpy())
        ood = _overcooked_batch(net, 40, 1)["observation"]
        gen = torch.Generator().manual_seed(3)
        term = EnergyRegularization(e, net, ring, ood, gen, torch.device("cpu"))
        calls = {"features": 0, "forwards": 0}
        real = OvercookedTrunk.relational

        def counted(self, obs, real=real):
            calls["features"] += 1
            return real(self, obs)
        net.policy_head.register_forward_hook(lambda *_: calls.__setitem__("forwards", calls["forwards"] + 1))
        opt = make_optimizer(net, c)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(OvercookedTrunk, "relational", counted)
            if batched:
                stats = ppo_update(PPOLoss(c), opt, net, batch, c, gen, [term])
            else:  # the update before: the network's own forward per minibatch, the term's own forwards
                loss_fn, rows, zero = PPOLoss(c), [], torch.zeros(())
                term.begin_update(0)
                for _ in range(c.epochs):
                    for mb in epoch_minibatches(batch, c, gen):
                        loss, row = minibatch_loss(loss_fn, loss_fn(net, mb), mb, [term], None, 0, zero)
                        opt.zero_grad(set_to_none=True)
                        loss.backward()
                        opt.step()
                        rows.append(row)
                from ebtl_core.ppo import average_stats
                stats = average_stats(rows)
        runs.append((stats, net, calls, gen.initial_seed(), torch.randint(10**9, (1,), generator=gen).item()))
    (new, net_new, calls_new, _, next_new), (old, net_old, calls_old, _, next_old) = runs
    minibatches = 2 * 3                                # epochs x ceil(160 / 64)
    assert calls_new == {"features": 3, "forwards": minibatches}          # batch, ID set, OOD set; one forward each
    assert calls_old == {"features": 3 * minibatches, "forwards": 3 * minibatches}
    assert next_new == next_old                                         # the same draws, in the same order
    assert new.loss_extra > 0
    assert new.as_dict() == pytest.approx(old.as_dict(), rel=1e-5, abs=1e-7)
    for a, b in zip(net_new.parameters(), net_old.parameters()):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-6)
