"""The PPO update's building blocks that the recipe's loop (``recipes/ppo.py``) calls: GAE over a whole
batch with one critic call (:class:`BatchGAE`) and per-network gradient clipping (:func:`clip_grad_norms`)."""

from __future__ import annotations

import torch
from tensordict import TensorDict


class BatchGAE:
    """``gae(data)``: TorchRL's ``GAE`` on a batch ``[n, T]`` (writes ``advantage``, ``value_target``).

    V(s_t) and V(s_t+1) come from one critic call over each row's T+1 observations (the
    ``T`` observations and the last next one), valid when no episode ends before the
    batch's last step: the recipe's batches (whole days or day prefixes, reset every
    batch). Otherwise TorchRL's own shifted path, which inserts the reset observations.
    Both give the same values; this one skips that path's scatter (a third of GAE's time).
    """

    def __init__(self, critic, gamma: float, lmbda: float) -> None:
        from torchrl.objectives.value import GAE

        self.critic = critic
        self.gae = GAE(gamma=gamma, lmbda=lmbda, value_network=None, average_gae=False)  # reads the values
        self.general = GAE(gamma=gamma, lmbda=lmbda, value_network=critic, average_gae=False, shifted=True)

    def __call__(self, data):
        if data.ndim != 2 or bool(data["next", "done"][:, :-1].any()):
            return self.general(data)
        n, T = data.shape
        obs = {k: torch.cat([data[k], data["next", k][:, -1:]], dim=1) for k in self.critic.in_keys}
        key = self.gae.tensor_keys.value  # the critic's output key, where GAE reads V
        v = self.critic(TensorDict(obs, batch_size=[n, T + 1]))[key]
        data[key], data["next", key] = v[:, :-1], v[:, 1:]
        return self.gae(data)


def clip_grad_norms(optimizer, max_norm: float) -> list[float]:
    """Clip each parameter group's gradient norm to ``max_norm`` (0: no clipping); the norms before clipping."""
    out = []
    for g in optimizer.param_groups:
        params = [q for q in g["params"] if q.grad is not None]
        if not params:
            out.append(float("nan"))
        elif max_norm > 0:
            out.append(float(torch.nn.utils.clip_grad_norm_(params, max_norm, foreach=True)))
        else:
            out.append(float(torch.linalg.vector_norm(torch.stack([q.grad.norm() for q in params]))))
    return out
