"""NM-RL matching (paper Eqs. 5-7): immediate cost gain plus the change in discounted state value.

For each feasible vehicle v (its best insertion chosen by the myopic route cost, β = 0, as the
paper's immediate-gain term is the myopic cost):

    gain_v = λ·(c(v, ξ) - c(v, ξ')) + γ^{Δt'}·V(S'_v) - γ^{Δt}·V(S_v)

S_v is the vehicle's final scheduled stop (its zone and the interval of its planned arrival)
before the insertion -- an idle vehicle's is its position now -- and S'_v after it; Δt, Δt' are
whole 5-minute intervals from now to those arrivals; arrivals after the day use the last interval.
The vehicle with the largest gain wins (ties: the lowest vehicle index).
"""

from __future__ import annotations

import numpy as np

from ridepool_sumo.core import choice_rules
from ridepool_sumo.core.choice_rules import ChoiceRule
from ridepool_sumo.core.insertion import Candidates, CostWeights
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.learning.td import ValueTable
from ridepool_sumo.policies.base import MatchingPolicy

LAMBDA_DEFAULT = 0.005
"""The paper's λ. Eq. 7 measured on the shipped table (``python -m ridepool_sumo.estimate_lambda
--date 2024-02-22 --fleet 1000 --lambda L``; costs in seconds) gives L = 0.005 -> 0.00030,
0.0003 -> 0.00070, 0.0007 -> 0.00072: a fixed point near 0.0007. That ratio of means is dominated
by far, costly candidates that are never chosen; with it NM-RL (2024-02-22, static) serves a few
points more at 700-1000 vehicles but with longer waits and rides than myopic, while 0.005 serves
more at 1500-2000 and shortens waits and rides at every fleet size, as the paper reports. So the
default stays 0.005; ``--lambda`` sets another."""


class NMRLPolicy(MatchingPolicy):
    name = "nm-rl"

    def __init__(self, params: ServiceParams, values: ValueTable, node_zone: np.ndarray, lam: float = LAMBDA_DEFAULT):
        self.weights = CostWeights(theta=params.theta, alpha=params.alpha, beta=0.0)
        self.values = values
        self.node_zone = np.asarray(node_zone)
        self.lam = float(lam)
        self.gamma = values.config.gamma
        self._last: dict = {}

    def evaluate(self, candidates: Candidates, now: float) -> tuple[np.ndarray, np.ndarray]:
        """(future gain, immediate cost gain c(ξ) - c(ξ')) of every candidate."""
        v = self.values
        k_now = np.floor(now / v.config.interval_s)
        dt_before = np.floor(candidates.end_time_before / v.config.interval_s) - k_now
        dt_after = np.floor(candidates.end_time_after / v.config.interval_s) - k_now
        value_before = v.lookup(candidates.end_time_before, self.node_zone[candidates.end_node_before])
        value_after = v.lookup(candidates.end_time_after, self.node_zone[candidates.end_node_after])
        future = self.gamma**dt_after * value_after - self.gamma**dt_before * value_before
        return future, candidates.cost_before - candidates.cost_after

    def choose(self, candidates: Candidates, now: float) -> int:
        if len(candidates) == 0:
            return -1
        future, cost_gain = self.evaluate(candidates, now)
        score = self.lam * cost_gain + future
        k = int(np.argmax(score))
        record = (score[k], future[k], future.sum(), cost_gain.sum())
        self._last = dict(zip(choice_rules.NM_RL_RECORD, map(float, record)))
        return k

    def decision_record(self) -> dict:
        return self._last

    def choice_rule(self) -> ChoiceRule:
        c = self.values.config
        return choice_rules.nm_rl(self.values.value, self.node_zone, self.lam, self.gamma, c.interval_s)

    def describe(self) -> dict:
        return {**super().describe(), "lambda": self.lam, "gamma": self.gamma, "value_days": list(self.values.days)}
