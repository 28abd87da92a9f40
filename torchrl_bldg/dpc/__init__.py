"""Differentiable predictive control: the policy trained by backpropagation through the ROM.

See :mod:`.trainer` (:class:`DPC`, :class:`DPCConfig`); the recipe is ``recipes/dpc.py``.
"""

from .trainer import DPC, DPCConfig

__all__ = ["DPC", "DPCConfig"]
