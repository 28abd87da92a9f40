"""Stage 1: OpenAI-ES on the shared policy network (algorithm code only, no I/O).

* :mod:`.core` — :class:`OpenAIES`, :class:`ESConfig`, the :class:`EpisodicTask` protocol.
* :mod:`.noise` — seeds and perturbation distributions (dense Gaussian, low-rank).
* :mod:`.population` — member layout and the vmapped population forward passes.
* :mod:`.shaping` — centered-rank fitness shaping.
* :mod:`.optim` — deterministic Adam and SGD with momentum on a parameter TensorDict.
* :mod:`.ray_backend` — the same algorithm with the population split over Ray actors.
* :mod:`.tasks` — small synthetic tasks (tests, smoke runs).
"""

from .core import EpisodicTask, ESConfig, OpenAIES, PopulationResult
from .noise import NoiseLayout, derive_seed, pair_seeds
from .optim import TensorDictAdam, TensorDictSGD
from .population import member_range, num_pairs, population_policy
from .shaping import centered_ranks, shape_fitness

__all__ = [
    "ESConfig",
    "EpisodicTask",
    "NoiseLayout",
    "OpenAIES",
    "PopulationResult",
    "TensorDictAdam",
    "TensorDictSGD",
    "centered_ranks",
    "derive_seed",
    "member_range",
    "num_pairs",
    "pair_seeds",
    "population_policy",
    "shape_fitness",
]
