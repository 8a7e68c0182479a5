import math

import numpy as np
import pytest
import torch

from ebtl_core.energy import energy_regularization_loss, energy_score, free_energy, threshold


def test_free_energy_matches_definition():
    logits = torch.tensor([[1.0, 2.0, 3.0], [-1.0, 0.0, 5.0]])
    for T in (1.0, 0.5, 2.0):
        expected = [-T * math.log(sum(math.exp(v / T) for v in row)) for row in logits.tolist()]
        assert free_energy(logits, T).tolist() == pytest.approx(expected, rel=1e-6)
        assert energy_score(logits, T).tolist() == pytest.approx([-e for e in expected], rel=1e-6)


def test_score_uses_raw_logits_not_normalised_ones():
    logits = torch.tensor([[4.0, 1.0, -2.0]])
    normalised = torch.distributions.Categorical(logits=logits).logits
    # the pitfall: the distribution's logits are log-softmax, whose logsumexp is 0 for every state
    assert energy_score(normalised).item() == pytest.approx(0.0, abs=1e-6)
    assert energy_score(logits).item() == pytest.approx(math.log(math.exp(4) + math.exp(1) + math.exp(-2)))


def test_masked_score_leaves_invalid_actions_out():
    logits = torch.tensor([[1.0, 2.0, 10.0]])
    mask = torch.tensor([[True, True, False]])
    assert energy_score(logits, mask=mask).item() == pytest.approx(math.log(math.e + math.e**2))


def test_shift_in_logits_shifts_score_by_same_amount():
    logits = torch.randn(5, 7)
    assert torch.allclose(energy_score(logits + 3.0), energy_score(logits) + 3.0, atol=1e-5)


def test_threshold_is_quantile_and_minus_one_guides_everywhere():
    scores = np.arange(101, dtype=float)
    assert threshold(scores, 0.0) == 0.0
    assert threshold(scores, 0.2) == pytest.approx(20.0)
    assert threshold(scores, 1.0) == 100.0
    assert threshold(scores, -1) == float("-inf")
    with pytest.raises(ValueError, match="q must be in"):
        threshold(scores, 1.5)
    with pytest.raises(ValueError, match="zero scores"):
        threshold(np.array([]), 0.5)


def test_regularisation_loss_hand_computed():
    phi_in = torch.tensor([8.0, 12.0])    # 8 is below m_in=10 by 2 -> 4; 12 fine
    phi_out = torch.tensor([16.0, 14.0])  # 16 above m_out=15 by 1 -> 1; 14 fine
    loss = energy_regularization_loss(phi_in, phi_out, 10.0, 15.0)
    assert loss.item() == pytest.approx(4.0 / 2 + 1.0 / 2)
    assert energy_regularization_loss(torch.tensor([11.0]), torch.tensor([3.0]), 10.0, 15.0).item() == 0.0


def test_regularisation_gradient_raises_id_scores_and_lowers_ood_scores():
    logits_in = torch.zeros(1, 4, requires_grad=True)
    logits_out = torch.full((1, 4), 20.0, requires_grad=True)
    loss = energy_regularization_loss(energy_score(logits_in), energy_score(logits_out), 10.0, 15.0)
    loss.backward()
    assert (logits_in.grad < 0).all()   # descending raises in-distribution phi
    assert (logits_out.grad > 0).all()  # descending lowers out-of-distribution phi


def test_state_ring_keeps_the_most_recent_states_oldest_first_across_the_wrap():
    from ebtl_core.states import StateRing
    ring = StateRing(5, (2,), np.float32)
    assert len(ring.recent(3)) == 0                       # empty: nothing yet
    ring.add(np.arange(6, dtype=np.float32).reshape(3, 2))          # states 0, 1, 2
    assert ring.recent(10)[:, 0].tolist() == [0, 2, 4]               # fewer than asked: all, oldest first
    ring.add(np.arange(6, 14, dtype=np.float32).reshape(4, 2))      # states 3..6: wraps past capacity 5
    assert ring.recent(5)[:, 0].tolist() == [4, 6, 8, 10, 12]        # states 2..6
    assert ring.recent(2)[:, 0].tolist() == [10, 12]


def test_energy_regularization_term_is_lambda_times_the_loss_over_recent_and_ood_states():
    """The teacher's loss term: lambda * L_energy, its ID states drawn from the ring's most recent
    in_frames (fixed at the start of the update; older states never), its OOD states from the fixed
    set, energy.batch of each per minibatch."""
    from types import SimpleNamespace

    from ebtl_core.energy import EnergyRegularization
    from ebtl_core.nets import build_actor_critic
    from ebtl_core.states import StateRing

    torch.manual_seed(0)
    net = build_actor_critic("mlp", (4,), 3)
    ring = StateRing(50, (4,), np.float32)
    ring.add(np.full((40, 4), 100.0, dtype=np.float32))             # old states: must never be drawn
    recent = np.random.default_rng(0).normal(size=(10, 4)).astype(np.float32)
    ring.add(recent)
    ood = torch.as_tensor(np.random.default_rng(1).normal(size=(7, 4)).astype(np.float32))
    cfg = SimpleNamespace(in_frames=10, batch=16, temperature=1.0, m_in=10.0, m_out=15.0, weight=0.3)
    term = EnergyRegularization(cfg, net, ring, ood, torch.Generator().manual_seed(5), torch.device("cpu"))
    term.begin_update(global_step=0)
    assert np.array_equal(term.ids, recent)
    ring.add(np.full((5, 4), 100.0, dtype=np.float32))              # states added mid-update: not used
    got = term.extra_loss(None, None, 0)
    g = torch.Generator().manual_seed(5)                             # the same draws, by hand
    pick_in, pick_out = torch.randint(10, (16,), generator=g), torch.randint(7, (16,), generator=g)
    phi_in = energy_score(net.logits(torch.as_tensor(recent[pick_in.numpy()])))
    phi_out = energy_score(net.logits(ood[pick_out]))
    assert got.item() == pytest.approx(0.3 * energy_regularization_loss(phi_in, phi_out, 10.0, 15.0).item(), rel=1e-6)
    assert got.item() > 0 and got.requires_grad                       # a loss the update can follow
