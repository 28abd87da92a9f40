"""Stage 2, PPO: its hyper-parameters (:class:`PPOConfig`, :mod:`.config`) and the update's building
blocks (:class:`BatchGAE`, :func:`clip_grad_norms`, :mod:`.updates`).

The PPO loop itself — TorchRL's ``Collector`` over the batched env, ``GAE``, ``ClipPPOLoss``
minibatch updates — is written out in ``recipes/ppo.py``, as in TorchRL's sota-implementations.
"""

from .config import PPOConfig
from .updates import BatchGAE, clip_grad_norms

__all__ = ["BatchGAE", "PPOConfig", "clip_grad_norms"]
