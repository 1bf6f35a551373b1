"""What a matching policy is: a cost model for the insertion search and a choice among vehicles."""

from __future__ import annotations

from abc import ABC, abstractmethod

from ridepool_sumo.core.choice_rules import ChoiceRule
from ridepool_sumo.core.insertion import Candidates, CostWeights


class MatchingPolicy(ABC):
    """Chooses the vehicle for one request from its feasible candidates.

    ``weights`` is the route cost the insertion search minimises per vehicle; ``choose`` sees, per
    candidate vehicle, that best insertion's cost before and after and the final scheduled stop
    (node and time) before and after, which is what value-based policies need.
    """

    name: str = ""
    weights: CostWeights

    def choice_rule(self) -> ChoiceRule | None:
        """``choose`` as a compiled rule (``core/choice_rules.py``): the controller's loop then runs
        compiled, with the same decisions. None: the loop calls ``choose`` (any policy can)."""
        return None

    @abstractmethod
    def choose(self, candidates: Candidates, now: float) -> int:
        """Index into ``candidates`` of the chosen vehicle, or -1 to leave the request pending."""

    def decision_record(self) -> dict:
        """Extra columns for the assignments table about the last decision (none by default)."""
        return {}

    def describe(self) -> dict:
        return {"name": self.name, "theta": self.weights.theta, "alpha": self.weights.alpha, "beta": self.weights.beta}
