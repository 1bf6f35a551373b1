"""Cost-minimising matching: the myopic policy and the NM-beta lookahead.

NM-beta follows Hyytiä, Penttinen and Sulonen (2012), "Non-myopic vehicle and route selection in
dynamic DARP with travel time and workload objectives" (Computers & OR 39(12)), as used by the
paper's predecessor (Namdarpour et al. 2024): a vehicle's route cost gains a term growing with the
square of its remaining work, (1-θ)·β·T², so that long routes are penalised beyond their direct cost
and future requests find shorter queues (the queueing-theoretic value of a server's backlog is
quadratic in it). The vehicle with the smallest cost increase c(v, ξ') - c(v, ξ) wins; β = 0 is
the myopic policy of paper Eq. 1, β = 0.005 the paper's calibrated NM-beta.
"""

from __future__ import annotations

import numpy as np

from ridepool_sumo.core import choice_rules
from ridepool_sumo.core.choice_rules import ChoiceRule
from ridepool_sumo.core.insertion import Candidates, CostWeights
from ridepool_sumo.core.params import ServiceParams
from ridepool_sumo.policies.base import MatchingPolicy

NM_BETA_DEFAULT = 0.005


class CostIncreasePolicy(MatchingPolicy):
    """argmin over feasible vehicles of c(v, ξ') - c(v, ξ); ties go to the lowest vehicle index."""

    def __init__(self, name: str, params: ServiceParams, beta: float):
        self.name = name
        self.weights = CostWeights(theta=params.theta, alpha=params.alpha, beta=beta)

    def choose(self, candidates: Candidates, now: float) -> int:
        if len(candidates) == 0:
            return -1
        return int(np.argmin(candidates.cost_increase))

    def choice_rule(self) -> ChoiceRule:
        return choice_rules.least_cost_increase()


def myopic(params: ServiceParams, beta: float | None = None) -> CostIncreasePolicy:
    return CostIncreasePolicy("myopic", params, 0.0 if beta is None else beta)


def nm_beta(params: ServiceParams, beta: float | None = None) -> CostIncreasePolicy:
    return CostIncreasePolicy("nm-beta", params, NM_BETA_DEFAULT if beta is None else beta)
