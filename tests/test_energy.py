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
