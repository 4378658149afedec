"""Sequential strategies: one interface for every way of spending the budget.

:class:`Strategy` (``base``) is the interface: ``propose(history, step, budget_left)``
and ``recommend(history)``. The strategies of Sec. 5.3.1 are :class:`FixedSplit`
(model-based, mixed-k, model-free: ``N_mb + k L <= N_tot``, queries uniform in
``Theta``); :class:`BOPlant` is Bayesian optimisation on the plant alone (``fixed``);
:class:`SafeSequential` is ``auto`` (``safe``); :class:`SafeOpt` is safe Bayesian
optimisation on the plant alone (``safeopt``); :class:`Simc` the SIMC tuning rule on the
identified model and :class:`RelayTuning` a relay experiment with the Ziegler-Nichols rule (``rules``); :func:`make_strategy` builds one by name
(``registry``).
"""

from .base import DEFAULT_DESIGN, Evidence, Strategy, choose_theta, training_points
from .fixed import BOPlant, FixedSplit, next_query
from .registry import STRATEGIES, make_strategy, split_of, strategy_names
from .safe import AUTO_SPLIT, SafeOptions, SafeSequential, SafeState, Trust, default_n_mb
from .rules import RelayTuning, Simc
from .safeopt import SafeOpt, SafeOptSets, safeopt_sets

__all__ = ["Strategy", "Evidence", "FixedSplit", "BOPlant", "SafeSequential", "SafeOptions", "SafeState", "Trust",
           "SafeOpt", "SafeOptSets", "safeopt_sets", "Simc", "RelayTuning",
           "AUTO_SPLIT", "DEFAULT_DESIGN", "STRATEGIES", "make_strategy", "strategy_names", "split_of",
           "default_n_mb", "next_query", "training_points", "choose_theta"]
