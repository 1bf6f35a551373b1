"""The compiled choice rules against the policies' ``choose`` in Python, number for number."""

from __future__ import annotations

import numpy as np
import pytest

from ridepool_sumo.core.choice_rules import NM_RL_RECORD, choose, pairwise_sum
from ridepool_sumo.core.insertion import Candidates
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.learning.td import ValueTable
from ridepool_sumo.policies import make_policy


def test_pairwise_sum_is_numpy_s_sum_to_the_bit():
    rng = np.random.default_rng(1)
    for n in [*range(0, 300), 511, 1024, 2000, 4097, 100_003]:
        a = rng.normal(size=n) * rng.uniform(1, 1e5)
        assert pairwise_sum(a, 0, n) == float(np.sum(a)), n


def random_candidates(rng: np.random.Generator, n: int, now: float) -> Candidates:
    """Plans ending up to 300 intervals ahead, costs on a coarse grid (ties happen)."""
    cost_before = rng.choice([0.0, 100.0, 250.0], n)
    return Candidates(
        vehicle=np.sort(rng.choice(5000, n, replace=False)).astype(np.int32),
        pickup_pos=np.zeros(n, np.int32),
        dropoff_pos=np.zeros(n, np.int32),
        cost_before=cost_before,
        cost_after=cost_before + rng.choice([50.0, 80.0, 120.0, 123.456], n),
        end_node_before=rng.integers(0, 30, n).astype(np.int32),
        end_time_before=now + rng.uniform(0, 300 * 300, n),
        end_node_after=rng.integers(0, 30, n).astype(np.int32),
        end_time_after=now + rng.uniform(0, 300 * 300, n),
    )


@pytest.mark.parametrize("policy", ["myopic", "nm-beta", "nm-rl"])
def test_a_rule_chooses_and_records_as_its_policy(policy):
    """Thousands of random candidate sets: the compiled rule's choice (ties to the first) and
    NM-RL's decision record equal the policy's ``choose`` and ``decision_record`` exactly; the
    discount's powers as numpy makes them (its pow differs from libm's in the last bit, e.g. 0.9**12)."""
    rng = np.random.default_rng(7)
    params = ServiceParams()
    values = ValueTable.zeros(30)
    values.value[:] = rng.choice([0.0, 10.0, 33.3, 120.0], values.value.shape)
    options = {"values": values, "node_zone": np.arange(30), "lam": 0.005} if policy == "nm-rl" else {}
    matching = make_policy(policy, params, **options)
    rule = matching.choice_rule()
    for case in range(2000):
        now = float(rng.uniform(0, 86_400))
        n = int(rng.integers(1, 200))
        cand = random_candidates(rng, n, now)
        outs = (
            cand.vehicle,
            cand.pickup_pos,
            cand.dropoff_pos,
            cand.cost_before,
            cand.cost_after,
            cand.end_node_before,
            cand.end_time_before,
            cand.end_node_after,
            cand.end_time_after,
        )
        record = np.full((len(NM_RL_RECORD), 1), np.nan)
        chosen = choose(rule, now, n, outs, np.empty((3, n)), record, 0)
        assert chosen == matching.choose(cand, now), case
        if policy == "nm-rl":
            assert dict(zip(NM_RL_RECORD, record[:, 0].tolist())) == matching.decision_record(), case
