"""The rollout: its per-step records (one row per env copy and step, each column what happened then)
and when it skips the teacher's forward pass."""
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ebtl_core.envs.fourrooms import FourRoomsConfig, make_batched
from ebtl_core.methods import EBTL, Kickstarting, Method, Teacher
from ebtl_core.nets import build_actor_critic
from ebtl_core.methods.ebtl import EBTLConfig
from ebtl_core.methods.ksrl import KSRLConfig
from ebtl_core.rollout import EnvCursor, collect

N, HORIZON, FIRST = 4, 40, 1000


def rollout(record: bool, with_teacher: bool = True, seed: int = 0):
    torch.manual_seed(0)
    student = build_actor_critic("grid_conv", (9, 9, 3), 7)
    teacher = Teacher(build_actor_critic("grid_conv", (9, 9, 3), 7), np.linspace(1.0, 3.0, 100)) if with_teacher else None
    if with_teacher:
        method = EBTL(EBTLConfig(q=0.3, delta0=0.7, decay_fraction=1.0), teacher, total_steps=4000)
    else:
        method = Method(None, None, total_steps=4000)
    env = make_batched(FourRoomsConfig(task="alt_goal", variant="target", num_envs=N, max_steps=12), seed=seed)
    obs, info = env.reset()
    # the env's own view of every step, to check the records against
    seen = {"episode_step": [], "familiar": []}
    step_fn = env.step

    def spying_step(action):
        seen["episode_step"].append(np.array(cursor.info["episode_step"]))
        seen["familiar"].append(np.array(cursor.info["familiar"]))
        return step_fn(action)

    env.step = spying_step
    cursor = EnvCursor(obs, info)
    batch = collect(env, cursor, student, method, teacher, HORIZON, FIRST, 4000,
                    torch.Generator().manual_seed(seed), torch.device("cpu"), record)
    return batch, {k: np.concatenate(v) for k, v in seen.items()}


def test_records_hold_one_row_per_copy_and_step_with_what_happened():
    batch, seen = rollout(record=True)
    rec, t = batch.records, batch.tensors
    assert all(len(v) == N * HORIZON for v in rec.values())
    assert rec["global_step"].tolist() == [FIRST + N * s for s in range(HORIZON) for _ in range(N)]
    assert rec["env_index"].tolist() == list(range(N)) * HORIZON
    assert (rec["episode_step"] == seen["episode_step"]).all()
    assert (rec["familiar"] == seen["familiar"]).all()
    assert (rec["action"] == t["action"].numpy().reshape(-1)).all()
    assert (rec["reward"] == t["reward"].numpy().reshape(-1)).all()
    assert (rec["done"] == t["done"].numpy().reshape(-1)).all()
    assert rec["done"].any() and rec["reward"].dtype == np.float32  # short episodes: some end in the window
    assert (rec["guided"] == t["guided"].numpy().reshape(-1)).all() and rec["guided"].any()
    assert (rec["correct"] == (rec["guided"] & rec["familiar"])).all()
    # the gate's fields: tau fixed, delta decaying with the global step, guided only in distribution
    assert np.unique(rec["tau"]).size == 1
    assert rec["delta"][0] > rec["delta"][-1]
    assert not (rec["guided"] & ~rec["in_distribution"]).any()
    assert (rec["in_distribution"] == (rec["phi"] >= rec["tau"])).all()


def test_recording_changes_nothing_it_records():
    on, _ = rollout(record=True)
    off, _ = rollout(record=False)
    assert off.records == {}
    for k, v in on.tensors.items():
        assert torch.equal(v, off.tensors[k]), k


def test_without_teacher_there_are_no_guidance_columns():
    batch, _ = rollout(record=True, with_teacher=False)
    assert set(batch.records) == {"global_step", "env_index", "episode_step", "familiar", "action", "reward", "done",
                                  "cell_x", "cell_y", "facing"}  # env state, not guidance


# -- skipping the teacher's forward pass once nothing can use it

def run_with(method_for, record: bool, first: int = FIRST, energy_cfg=None, with_teacher: bool = True):
    """One rollout with ``method_for(teacher)``; returns the batch, how often the teacher's network
    ran, and the generator's final state."""
    torch.manual_seed(0)
    student = build_actor_critic("grid_conv", (9, 9, 3), 7)
    teacher = Teacher(build_actor_critic("grid_conv", (9, 9, 3), 7), np.linspace(1.0, 3.0, 100)) if with_teacher else None
    calls = []
    if teacher is not None:
        logits = teacher.net.logits
        teacher.net.logits = lambda obs: calls.append(1) or logits(obs)
    env = make_batched(FourRoomsConfig(task="alt_goal", variant="target", num_envs=N, max_steps=12), seed=0)
    obs, info = env.reset()
    gen = torch.Generator().manual_seed(0)
    batch = collect(env, EnvCursor(obs, info), student, method_for(teacher), teacher, HORIZON, first, 4000, gen,
                    torch.device("cpu"), record, energy_cfg)
    return batch, len(calls), gen.get_state()


def ebtl_until(zero_at: float):
    return lambda teacher: EBTL(EBTLConfig(q=0.3, delta0=0.7, decay_fraction=zero_at), teacher, total_steps=4000)


class AlwaysTeacher(EBTL):
    """EBTL that never lets the rollout skip its teacher (the reference for skipping)."""

    def teacher_in_use(self, global_step):
        return True


def test_teacher_is_skipped_once_delta_is_zero_and_nothing_is_recorded_and_nothing_changes():
    # delta reaches 0 at 500 steps, the rollout starts at 1000: no step can be guided
    skipped, calls, state = run_with(ebtl_until(0.125), record=False)
    assert calls == 0 and "teacher_logp" not in skipped.tensors and not skipped.tensors["guided"].any()
    ran, ref_calls, ref_state = run_with(lambda t: AlwaysTeacher(EBTLConfig(q=0.3, delta0=0.7, decay_fraction=0.125), t, 4000),
                                         record=False)
    assert ref_calls == HORIZON
    for k, v in skipped.tensors.items():
        assert torch.equal(v, ran.tensors[k]), k
    assert torch.equal(state, ref_state)  # the method drew the same random numbers either way


def test_teacher_runs_while_it_may_act_or_while_its_phi_is_recorded():
    _, calls, _ = run_with(ebtl_until(1.0), record=False)       # delta > 0
    assert calls == HORIZON
    batch, calls, _ = run_with(ebtl_until(0.125), record=True)  # delta = 0, but phi goes into the step rows
    assert calls == HORIZON and "phi" in batch.records and not batch.records["guided"].any()


def test_kickstarting_keeps_the_teacher_log_probs_while_its_weight_is_positive():
    def ksrl(zero_at):
        return lambda teacher: Kickstarting(KSRLConfig(decay_fraction=zero_at), teacher, total_steps=4000)
    batch, calls, _ = run_with(ksrl(1.0), record=False)
    assert calls == HORIZON and batch.tensors["teacher_logp"].shape == (HORIZON, N, 7)
    batch, calls, _ = run_with(ksrl(0.125), record=False)
    assert calls == 0 and "teacher_logp" not in batch.tensors


def test_a_method_that_guides_after_saying_the_teacher_is_out_of_use_is_an_error():
    class Liar(Method):
        def teacher_in_use(self, global_step):
            return False

        def teacher_acts(self, ctx):
            return torch.ones(ctx.episode_step.shape[0], dtype=torch.bool), {}

    with pytest.raises(RuntimeError, match="out of use from step 1000"):
        run_with(lambda teacher: Liar(None, teacher, 4000), record=False)


def test_a_teachers_own_energy_is_computed_once_per_rollout_and_only_when_recorded(monkeypatch):
    import ebtl_core.rollout as rollout_mod
    calls = []
    score = rollout_mod.energy_score
    monkeypatch.setattr(rollout_mod, "energy_score", lambda *a: calls.append(1) or score(*a))
    energy_cfg = SimpleNamespace(temperature=1.0)
    off, _, _ = run_with(lambda t: Method(None, None, 4000), record=False, energy_cfg=energy_cfg, with_teacher=False)
    assert calls == []
    on, _, _ = run_with(lambda t: Method(None, None, 4000), record=True, energy_cfg=energy_cfg, with_teacher=False)
    assert len(calls) == 1 and on.records["phi"].shape == (N * HORIZON,)  # one batched score per rollout
    for k, v in off.tensors.items():
        assert torch.equal(v, on.tensors[k]), k


def test_a_collector_driven_from_outside_equals_collect():
    """The population drives rollout.Collector with forwards it computes itself: given the same
    logits and values, the batch is collect's, draw for draw. Its forwards run under the same oneDNN
    switch as collect's (and the population's): on an AVX-512 CPU oneDNN's convolution and PyTorch's
    native one differ in the last bits."""
    from ebtl_core.rollout import ONEDNN_MIN_BATCH, Collector, onednn
    ref, _ = rollout(record=True)
    torch.manual_seed(0)
    student = build_actor_critic("grid_conv", (9, 9, 3), 7)
    teacher = Teacher(build_actor_critic("grid_conv", (9, 9, 3), 7), np.linspace(1.0, 3.0, 100))
    method = EBTL(EBTLConfig(q=0.3, delta0=0.7, decay_fraction=1.0), teacher, total_steps=4000)
    env = make_batched(FourRoomsConfig(task="alt_goal", variant="target", num_envs=N, max_steps=12), seed=0)
    obs, info = env.reset()
    cursor = EnvCursor(obs, info)
    c = Collector(env, cursor, method, teacher, HORIZON, FIRST, 4000, torch.Generator().manual_seed(0),
                  torch.device("cpu"), True)
    with torch.no_grad(), onednn(N >= ONEDNN_MIN_BATCH):
        for _ in range(HORIZON):
            o = c.obs()
            logits, value = student(o)
            c.step(logits, value, teacher.net.logits(o), lambda x: student(x)[1])
        batch = c.finish(student(torch.as_tensor(cursor.obs))[1])
    assert batch.tensors.keys() == ref.tensors.keys()
    assert all(torch.equal(batch.tensors[k], ref.tensors[k]) for k in ref.tensors)
    assert all(np.array_equal(batch.records[k], ref.records[k]) for k in ref.records)


# -- what the PPO update is given: behaviour log-probs, valid actions, value-loss weights


def test_behaviour_log_prob_is_the_teachers_on_guided_steps_and_the_students_elsewhere():
    """The off-policy correction rests on this: action_log_prob is log pi_T(a|s) where the teacher
    acted and log pi_S(a|s) where the student did (recomputed here from the two networks, which
    rollout() builds after the same torch seed), and every action taken is valid under the mask."""
    from ebtl_core.nets import masked_log_probs

    batch, _ = rollout(record=False)
    t = batch.tensors
    torch.manual_seed(0)
    student = build_actor_critic("grid_conv", (9, 9, 3), 7)
    teacher = build_actor_critic("grid_conv", (9, 9, 3), 7)
    obs, mask, action = t["observation"].flatten(0, 1), t["action_mask"].flatten(0, 1), t["action"].flatten()
    with torch.no_grad():
        s_lp = masked_log_probs(student.logits(obs), mask).gather(1, action[:, None]).squeeze(1)
        t_lp = masked_log_probs(teacher.logits(obs), mask).gather(1, action[:, None]).squeeze(1)
    guided = t["guided"].flatten()
    assert guided.any() and (~guided).any()
    assert not torch.allclose(s_lp[guided], t_lp[guided], atol=1e-3)   # the two differ: the test can tell them apart
    assert torch.allclose(t["action_log_prob"].flatten()[guided], t_lp[guided], atol=1e-5)
    assert torch.allclose(t["action_log_prob"].flatten()[~guided], s_lp[~guided], atol=1e-5)
    assert torch.allclose(t["student_log_prob"].flatten(), s_lp, atol=1e-5)
    assert mask.gather(1, action[:, None]).all()                     # never an invalid action, by either policy


def test_value_loss_weight_is_the_clamped_student_over_behaviour_ratio():
    """Runner.update_batch: value_weight = min(exp(log pi_S - log pi_behaviour), ppo.value_ratio_max):
    1 on the student's own steps, the detached ratio on teacher steps, never above the cap."""
    from ebtl_core.runner import Runner

    batch, _ = rollout(record=False)
    t = batch.tensors
    ratio = (t["student_log_prob"] - t["action_log_prob"]).exp().flatten()
    guided = t["guided"].flatten()
    cap = float(ratio[guided].quantile(0.9))  # above 1 (the student's own steps), below some teacher steps
    assert cap > 1
    recipe = SimpleNamespace(ppo=SimpleNamespace(gamma=0.99, gae_lambda=0.95, value_ratio_max=cap))
    flat = Runner.update_batch(SimpleNamespace(recipe=recipe, ring=None), batch)
    w = flat["value_weight"]
    assert torch.equal(w[~guided], torch.ones(int((~guided).sum())))
    assert torch.allclose(w[guided], ratio[guided].clamp(max=cap))
    assert (w[guided] == cap).any() and (w[guided] < cap).any()
