"""Baselines of the seed's chapter 4 on the same plant/budget/policy interfaces:
PILCO (Algorithm 1), REINFORCE (Algorithm 2) and Bayesian optimisation on the plant alone."""

from .bo import BOConfig, bo_on_plant
from .reinforce import ReinforceConfig, reinforce, score_function_gradient

__all__ = ["BOConfig", "bo_on_plant", "ReinforceConfig", "reinforce", "score_function_gradient"]
