"""ES optimizers on a parameter TensorDict: Adam (RLlib ES) and SGD with momentum (OpenAI-ES).

Written with plain elementwise tensor ops (no fused multiply-add kernels, no reductions), so
the same gradient gives bit-identical parameters on every process regardless of its thread
count — the Ray backend's actors keep replicas of the center in sync from scalars only.

Update for a *descent* gradient ``g`` (the ES search gradient enters as ``-ĝ + λθ``)::

    t ← t + 1;  a = α √(1 - β2^t) / (1 - β1^t)
    m ← β1 m + (1 - β1) g;  v ← β2 v + (1 - β2) g²;  θ ← θ - a · m / (√v + ε)

and of SGD with momentum as OpenAI's ``es`` code has it (``optimizers.SGD``)::

    v ← μ v + (1 - μ) g;  θ ← θ - α v

Both expose ``lr`` (an ES learning-rate schedule sets it before each step), ``step``,
``state_dict`` / ``load_state_dict`` and ``moments()`` (the state tensors, for fingerprints).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase


class TensorDictAdam:
    """Adam state (``m``, ``v``, step ``t``) for a parameter TensorDict.

    Args:
        params: the parameter TensorDict (defines structure, dtype, device).
        lr: step size α (paper: 1e-2 for ES; 5e-6 … 1e-6 for the fine-tuning ablation).
        beta1, beta2, eps: Adam constants.
    """

    def __init__(
        self, params: TensorDictBase, lr: float, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8
    ) -> None:
        if lr <= 0:
            raise ValueError(f"learning rate must be positive, got {lr}")
        self.lr = float(lr)
        self.beta1, self.beta2, self.eps = float(beta1), float(beta2), float(eps)
        self.m = params.detach().clone().zero_()
        self.v = params.detach().clone().zero_()
        self.t = 0

    @torch.no_grad()
    def step(self, params: TensorDictBase, grad: TensorDictBase) -> TensorDictBase:
        """Apply one update to ``params`` in place; returns the step ``Δθ`` (a TensorDict)."""
        self.t += 1
        a = self.lr * math.sqrt(1.0 - self.beta2**self.t) / (1.0 - self.beta1**self.t)
        b1, b2 = self.beta1, self.beta2
        steps = {}
        for key, g in grad.items(include_nested=True, leaves_only=True):
            m, v, p = self.m.get(key), self.v.get(key), params.get(key)
            m.mul_(b1).add_(g * (1.0 - b1))
            v.mul_(b2).add_((g * g) * (1.0 - b2))
            step = (m / (v.sqrt() + self.eps)) * (-a)
            p.add_(step)
            steps[key] = step
        out = grad.empty()
        for key, s in steps.items():
            out.set(key, s)
        return out

    def moments(self) -> tuple[TensorDictBase, ...]:
        """The state tensors (first and second moments)."""
        return (self.m, self.v)

    def state_dict(self) -> dict[str, Any]:
        """Plain tensors and numbers (loadable with ``torch.load(weights_only=True)``)."""
        return {
            "kind": "adam",
            "m": self.m.flatten_keys(".").to_dict(),
            "v": self.v.flatten_keys(".").to_dict(),
            "t": self.t,
            "lr": self.lr,
            "beta1": self.beta1,
            "beta2": self.beta2,
            "eps": self.eps,
        }

    def load_state_dict(self, state: dict[str, Any], lr: float | None = None) -> None:
        """Restore moments and step count; ``lr`` overrides the stored step size if given."""
        _check_kind(state, "adam")
        for name, store in (("m", self.m), ("v", self.v)):
            flat = store.flatten_keys(".")
            src = state[name]
            if set(src) != set(flat.keys()):
                raise KeyError(
                    f"Adam state '{name}' keys differ from the parameters: {sorted(set(src) ^ set(flat.keys()))}"
                )
            for k, t in src.items():
                store.get(tuple(k.split("."))).copy_(t)
        self.t = int(state["t"])
        self.lr = float(lr if lr is not None else state["lr"])
        self.beta1, self.beta2, self.eps = float(state["beta1"]), float(state["beta2"]), float(state["eps"])


class TensorDictSGD:
    """SGD with momentum (OpenAI-ES): ``v ← μ v + (1 - μ) g``, ``θ ← θ - α v``.

    Args:
        params: the parameter TensorDict (defines structure, dtype, device).
        lr: step size α.
        momentum: μ in [0, 1) (OpenAI-ES: 0.9).
    """

    def __init__(self, params: TensorDictBase, lr: float, momentum: float = 0.9) -> None:
        if lr <= 0:
            raise ValueError(f"learning rate must be positive, got {lr}")
        if not 0 <= momentum < 1:
            raise ValueError(f"momentum={momentum}: must be in [0, 1)")
        self.lr, self.momentum = float(lr), float(momentum)
        self.v = params.detach().clone().zero_()
        self.t = 0

    @torch.no_grad()
    def step(self, params: TensorDictBase, grad: TensorDictBase) -> TensorDictBase:
        """Apply one update to ``params`` in place; returns the step ``Δθ`` (a TensorDict)."""
        self.t += 1
        mu = self.momentum
        out = grad.empty()
        for key, g in grad.items(include_nested=True, leaves_only=True):
            v = self.v.get(key)
            v.mul_(mu).add_(g * (1.0 - mu))
            step = v * (-self.lr)
            params.get(key).add_(step)
            out.set(key, step)
        return out

    def moments(self) -> tuple[TensorDictBase, ...]:
        """The state tensors (the velocity)."""
        return (self.v,)

    def state_dict(self) -> dict[str, Any]:
        """Plain tensors and numbers (loadable with ``torch.load(weights_only=True)``)."""
        return {
            "kind": "sgd",
            "v": self.v.flatten_keys(".").to_dict(),
            "t": self.t,
            "lr": self.lr,
            "momentum": self.momentum,
        }

    def load_state_dict(self, state: dict[str, Any], lr: float | None = None) -> None:
        """Restore the velocity and step count; ``lr`` overrides the stored step size if given."""
        _check_kind(state, "sgd")
        flat = self.v.flatten_keys(".")
        if set(state["v"]) != set(flat.keys()):
            raise KeyError(f"SGD state keys differ from the parameters: {sorted(set(state['v']) ^ set(flat.keys()))}")
        for k, t in state["v"].items():
            self.v.get(tuple(k.split("."))).copy_(t)
        self.t = int(state["t"])
        self.lr = float(lr if lr is not None else state["lr"])
        self.momentum = float(state["momentum"])


def _check_kind(state: dict[str, Any], kind: str) -> None:
    # states written before SGD existed carry no kind: they are Adam's
    found = state.get("kind", "adam")
    if found != kind:
        raise ValueError(f"optimizer state is {found!r}, this run's es.optimizer is {kind!r}")
