import numpy as np
import pytest
import torch

from ebtl_core.methods import ActionAdvising, EBTL, FineTune, JumpStart, Kickstarting, Method, StepContext, Teacher, linear_decay
from ebtl_core.methods.ksrl import cross_entropy
from ebtl_core.nets import build_actor_critic, masked_log_probs
from ebtl_core.methods.ebtl import EBTLConfig, GuidanceConfig
from ebtl_core.methods.finetune import FineTuneConfig
from ebtl_core.methods.jsrl import JSRLConfig
from ebtl_core.methods.ksrl import KSRLConfig


def make_teacher(scores=None):
    net = build_actor_critic("grid_conv", (9, 9, 3), 7)
    return Teacher(net, np.asarray(scores if scores is not None else np.arange(100.0)))


def ctx(phi, step=0, total=1000, ep_step=None, seed=0):
    phi = torch.as_tensor(phi, dtype=torch.float32)
    ep = torch.as_tensor(ep_step if ep_step is not None else np.zeros(len(phi), dtype=int))
    return StepContext(step, total, ep, phi, torch.Generator().manual_seed(seed))


def test_linear_decay_reaches_zero_at_fraction():
    assert linear_decay(1.0, 0, 500) == 1.0
    assert linear_decay(1.0, 250, 500) == pytest.approx(0.5)
    assert linear_decay(0.8, 500, 500) == 0.0
    assert linear_decay(0.8, 900, 500) == 0.0


def test_ebtl_gate_is_threshold_and_probability():
    cfg = EBTLConfig(q=0.5, delta0=1.0, decay_fraction=0.5)
    m = EBTL(cfg, make_teacher(), total_steps=1000)
    assert m.tau == pytest.approx(49.5)
    phi = [10.0, 49.0, 50.0, 99.0]
    guided, fields = m.teacher_acts(ctx(phi, step=0))
    # delta(0) = 1 > p always: exactly the in-distribution states are guided
    assert guided.tolist() == [False, False, True, True]
    assert fields["in_distribution"].tolist() == [False, False, True, True]
    assert fields["delta"] == 1.0 and fields["tau"] == m.tau
    # at the decay point the teacher never acts, even in distribution
    guided, fields = m.teacher_acts(ctx(phi, step=500))
    assert fields["delta"] == 0.0 and not guided.any()


def test_ebtl_guides_with_probability_delta():
    cfg = EBTLConfig(q=0.0, delta0=1.0, decay_fraction=1.0)
    m = EBTL(cfg, make_teacher(), total_steps=1000)
    phi = np.full(20000, 500.0)
    guided, fields = m.teacher_acts(ctx(phi, step=700))   # delta = 0.3
    assert fields["delta"] == pytest.approx(0.3)
    assert guided.float().mean().item() == pytest.approx(0.3, abs=0.02)


def test_action_advising_is_ebtl_with_q_minus_one():
    cfg = GuidanceConfig(delta0=1.0, decay_fraction=0.5)
    m = ActionAdvising(cfg, make_teacher(), total_steps=1000)
    assert m.tau == float("-inf")
    guided, fields = m.teacher_acts(ctx([-1e6, 0.0, 1e6], step=0))
    assert guided.all() and fields["in_distribution"].all()


def test_methods_that_need_a_teacher_refuse_none():
    with pytest.raises(ValueError, match="needs a teacher"):
        EBTL(EBTLConfig(), None, 10)


def test_no_transfer_never_guides():
    guided, fields = Method(None, None, 10).teacher_acts(ctx([1.0, 2.0]))
    assert not guided.any() and fields == {}


def test_jsrl_linear_prefix_shrinks():
    cfg = JSRLConfig(schedule="linear", h0=40, decay_fraction=0.5)
    m = JumpStart(cfg, make_teacher(), total_steps=1000, episode_limit=100)
    assert m.horizon(0) == 40 and m.horizon(250) == 20 and m.horizon(500) == 0 and m.horizon(900) == 0
    guided, _ = m.teacher_acts(ctx([0.0] * 4, step=250, ep_step=[0, 19, 20, 50]))
    assert guided.tolist() == [True, True, False, False]


def test_ksrl_loss_is_cross_entropy_and_decays():
    cfg = KSRLConfig(weight0=2.0, decay_fraction=0.5)
    m = Kickstarting(cfg, make_teacher(), total_steps=1000)
    mask = torch.tensor([[True, True, False], [True, True, True]])
    t_logp = masked_log_probs(torch.tensor([[1.0, 0.0, 5.0], [0.0, 0.0, 0.0]]), mask)
    s_logits = torch.tensor([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]], requires_grad=True)
    s_logp = masked_log_probs(s_logits, mask)
    # hand computation of -sum_a pi_T(a) log pi_S(a), valid actions only
    pt, ps = t_logp.exp().detach().numpy(), s_logp.detach().numpy()
    h = [-(pt[0, 0] * ps[0, 0] + pt[0, 1] * ps[0, 1]), -(pt[1] * ps[1]).sum()]
    assert cross_entropy(t_logp, s_logp, mask).item() == pytest.approx(np.mean(h), rel=1e-5)
    loss = m.extra_loss(s_logits, {"action_mask": mask, "teacher_logp": t_logp}, 250)
    assert loss.item() == pytest.approx(1.0 * np.mean(h), rel=1e-5)  # weight 2 -> 1 halfway to the decay point
    assert m.extra_loss(s_logits, {"action_mask": mask, "teacher_logp": t_logp}, 500) is None
    loss.backward()
    assert s_logits.grad is not None
    guided, _ = m.teacher_acts(ctx([1.0, 2.0]))
    assert not guided.any()


def test_finetune_copies_teacher_and_freezes_trunk():
    teacher = make_teacher()
    student = build_actor_critic("grid_conv", (9, 9, 3), 7)
    FineTune(FineTuneConfig(), teacher, 10).init_student(student)
    for (name, p), q in zip(student.named_parameters(), teacher.net.parameters()):
        assert torch.equal(p, q), name
        assert p.requires_grad == (not name.startswith("trunk."))


def test_jsrl_advances_while_the_combined_policy_holds_its_best():
    from ebtl_core.methods.jsrl import advance
    cfg = JSRLConfig(schedule="curriculum", stages=4, window=2, tolerance=0.1)
    m = JumpStart(cfg, make_teacher(), total_steps=1000, episode_limit=100)
    assert m.horizon(0) == 100
    m.on_guided_evaluation(0, 0.5)            # window not full yet: no decision
    assert m.stage == 0
    m.on_guided_evaluation(0, 0.5)            # first full window (mean 0.5) sets the best only
    assert m.stage == 0 and m.best == 0.5 and m.tolerated == pytest.approx(0.45)
    m.on_guided_evaluation(0, 0.42)           # mean 0.46 >= 0.45: performance holds -> next stage
    assert m.stage == 1 and m.horizon(0) == 75 and m.best == 0.5   # the best is kept, not reset
    m.on_guided_evaluation(0, 0.2)            # mean 0.31 < 0.45: it does not hold -> stays
    assert m.stage == 1
    m.on_guided_evaluation(0, 0.9)            # mean 0.55 beats the best: advance and raise it
    assert m.stage == 2 and m.best == pytest.approx(0.55) and m.tolerated == pytest.approx(0.495)
    state = m.state_dict()
    m2 = JumpStart(cfg, make_teacher(), total_steps=1000, episode_limit=100)
    m2.load_state_dict(state)
    assert (m2.stage, m2.best, m2.tolerated, m2.returns) == (m.stage, m.best, m.tolerated, m.returns)
    for _ in range(10):
        m.on_guided_evaluation(0, 1.0)
    assert m.stage == 4 and m.horizon(0) == 0
    assert advance([1.0, 1.0], -float("inf"), -float("inf"), cfg)[0] is False   # the first window never moves


def test_jsrl_judges_the_combined_policy_and_reads_the_old_patience_key():
    import warnings
    cfg = JSRLConfig(schedule="curriculum", h0=30)
    m = JumpStart(cfg, make_teacher(), total_steps=1000, episode_limit=100)
    guide = m.eval_guidance(0)
    assert guide(np.array([0, 29, 30, 99])).tolist() == [True, True, False, False]
    assert JumpStart(JSRLConfig(schedule="linear"), make_teacher(), 1000).eval_guidance(0) is None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        old = JSRLConfig.model_validate({"patience": 3})
    assert old.window == 3 and any("patience" in str(w.message) for w in caught)


# -- teacher_in_use: when the rollout may skip the teacher's forward pass


def test_guidance_methods_use_the_teacher_until_delta_is_zero():
    for m in (EBTL(EBTLConfig(q=0.5, delta0=0.8, decay_fraction=0.5), make_teacher(), total_steps=1000),
              ActionAdvising(GuidanceConfig(delta0=0.8, decay_fraction=0.5), make_teacher(), total_steps=1000)):
        assert m.teacher_in_use(0) and m.teacher_in_use(499)
        assert not m.teacher_in_use(500) and not m.teacher_in_use(10_000)


def test_ebtl_without_phi_guides_nowhere_and_draws_the_same_numbers():
    m = EBTL(EBTLConfig(q=0.5, delta0=1.0, decay_fraction=0.5), make_teacher(), total_steps=1000)
    with_phi, without = ctx([10.0, 60.0, 99.0], step=600, seed=3), ctx([10.0, 60.0, 99.0], step=600, seed=3)
    without.phi = None
    m.teacher_acts(with_phi)
    guided, fields = m.teacher_acts(without)
    assert not guided.any() and guided.shape == (3,) and fields == {}
    assert torch.equal(with_phi.generator.get_state(), without.generator.get_state())


def test_jsrl_uses_the_teacher_while_its_horizon_is_positive():
    lin = JumpStart(JSRLConfig(schedule="linear", h0=40, decay_fraction=0.5), make_teacher(), 1000, episode_limit=100)
    assert lin.teacher_in_use(0) and lin.teacher_in_use(480)      # h(480) = 1
    assert not lin.teacher_in_use(500)
    cur = JumpStart(JSRLConfig(schedule="curriculum", stages=2, window=1), make_teacher(), 1000, episode_limit=100)
    assert cur.teacher_in_use(10_000)                               # stage 0 whatever the step
    for r in (0.5, 0.5, 0.5):
        cur.on_guided_evaluation(0, r)
    assert cur.stage == 2 and not cur.teacher_in_use(0)
    guided, _ = cur.teacher_acts(StepContext(0, 1000, torch.zeros(3, dtype=torch.long), None, torch.Generator()))
    assert not guided.any()                                          # and it needs no phi to say so


def test_ksrl_uses_the_teacher_and_the_student_logits_while_its_weight_is_positive():
    m = Kickstarting(KSRLConfig(weight0=1.0, decay_fraction=0.5), make_teacher(), total_steps=1000)
    assert m.teacher_in_use(0) and m.teacher_in_use(499) and not m.teacher_in_use(500)
    assert m.needs_student_logits()
    m.begin_update(500)
    assert not m.needs_student_logits()  # no second student forward for a term that adds nothing
    m.begin_update(100)
    assert m.needs_student_logits()


def test_finetune_and_no_transfer_never_use_the_teacher_in_the_rollout():
    assert not FineTune(FineTuneConfig(), make_teacher(), 10).teacher_in_use(0)
    assert not Method(None, make_teacher(), 10).teacher_in_use(0)


def test_a_plugin_that_guides_or_asks_for_a_teacher_is_assumed_to_use_it():
    class Guiding(Method):
        def teacher_acts(self, ctx):
            return ctx.phi > 0, {}

    class Needing(Method):
        needs_teacher = True

    assert Guiding(None, make_teacher(), 10).teacher_in_use(10**9)
    assert Needing(None, make_teacher(), 10).teacher_in_use(10**9)
