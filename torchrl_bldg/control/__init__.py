"""Classical controllers: the rule-based baseline and the MPC baselines (Pyomo lives here only)."""

from ..building.rule_based import RuleBasedController

__all__ = ["RuleBasedController"]
