"""Baselines of the thesis's chapter 4, one tuner signature for all:
``tuner(oracle, problem, config=None, random_state=None) -> TuneResult``.
PILCO (Algorithm 1), REINFORCE (Algorithm 2) and Bayesian optimisation on the plant alone."""

from .base import TuneResult
from .bo import BOConfig, bo_on_plant
from .reinforce import ReinforceConfig, reinforce, score_function_gradient

__all__ = ["TuneResult", "BOConfig", "bo_on_plant", "ReinforceConfig", "reinforce", "score_function_gradient"]
