"""a3c.tools.units: which hidden units of a saved network still fire."""

import torch

from a3c.model import ActorCritic
from a3c.tools.units import unit_report


def test_alive_counts_units_positive_on_some_observation_and_spread_reads_state_dependence():
    torch.manual_seed(0)
    model = ActorCritic((4, 48, 48), 4, hidden_size=8)
    obs = torch.randint(0, 256, (6, 4, 48, 48), dtype=torch.uint8)
    with torch.no_grad():
        # dense units 0-2 are +1 on every input, units 3-7 are -1 on every input: 3 of 8 alive
        model.dense[0].weight.zero_()
        model.dense[0].bias[:] = torch.tensor([1.0] * 3 + [-1.0] * 5)
    report = unit_report(model, obs)
    assert report["alive"][-1] == 3 / 8
    # the dense layer's output is the same for every observation, so the policy cannot depend on the state
    assert report["policy_spread"] == 0.0
    assert len(report["alive"]) == 3  # two conv layers and the dense layer
