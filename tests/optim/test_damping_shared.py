"""The damping rule shared by the general solver, nn.train and the online trainer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agvtrack.optim.lm import DampingRule, damped_trials


@pytest.mark.parametrize("rule", ["matlab", "delayed", "nielsen"])
def test_member_updates_equal_one_rule_per_member(rule):
    # a batch of rules updated together gives, member by member, the scalar rule's μ and ν
    rng = np.random.default_rng(4)
    b = 6
    mu0 = rng.uniform(1e-4, 1.0, b)
    batch = DampingRule.members(rule, mu0, mu_ceiling=1e6)
    singles = [DampingRule(rule, float(m), mu_ceiling=1e6) for m in mu0]
    for _ in range(12):
        members = np.flatnonzero(rng.random(b) < 0.7)
        accepted = rng.random(members.size) < 0.5
        rho = rng.uniform(-0.5, 1.5, members.size)
        rho[rng.random(members.size) < 0.2] = math.inf
        batch.update_members(members, accepted, rho)
        for k, i in enumerate(members):
            singles[i].update(bool(accepted[k]), float(rho[k]))
        np.testing.assert_array_equal(batch.mu, [s.mu for s in singles])
        np.testing.assert_array_equal(batch.active(), [not s.exhausted for s in singles])
        if rule == "nielsen":
            np.testing.assert_array_equal(batch.nu, [s.nu for s in singles])


def test_damped_trials_raise_mu_until_a_trial_is_accepted():
    rule = DampingRule("matlab", 1e-3)
    tried = []

    def trial(mu):
        tried.append(mu)
        return mu >= 1.0, math.nan  # accepted once μ has grown to 1

    assert damped_trials(rule, trial)
    np.testing.assert_allclose(tried, [1e-3, 1e-2, 1e-1, 1.0])
    assert rule.mu == pytest.approx(0.1)  # ÷10 after the accepted trial


def test_damped_trials_stop_at_the_ceiling():
    rule = DampingRule("delayed", 1.0, mu_ceiling=10.0)
    tried = []
    assert not damped_trials(rule, lambda mu: (tried.append(mu), (False, math.nan))[1])
    # ×2 from 1 while μ <= 10: 1, 2, 4, 8 and then 16 > 10 stops
    np.testing.assert_allclose(tried, [1.0, 2.0, 4.0, 8.0])
    assert rule.exhausted
