"""Population layout and batched evaluation of the ES population with :func:`torch.vmap`.

Members and pairs
-----------------
A population of ``P`` members is ``ceil(P/2)`` antithetic pairs; member ``m`` belongs to
pair ``m // 2`` with sign ``+1`` (even ``m``) or ``-1`` (odd ``m``): member parameters are
``θ + s·σ·ε_pair``. With odd ``P`` the last pair has only its ``+`` member.

Evaluation paths (all give the same outputs to float tolerance — tested)
------------------------------------------------------------------------
* :func:`lowrank_forward` — the fast path: ``vmap`` over the members of
  :meth:`PolicyMLP.perturbed_forward` with the *shared* center weights (the module's own
  parameters, not batched). Under ``vmap`` the center matmul of every layer becomes one
  ``(M·E, in) @ (in, out)`` matmul over the whole population (the roofline's own kernel),
  and each member adds its rank-``r`` term ``σ/√r ([h, 1] V) Uᵀ`` — ``O(r (in + out))`` work
  per observation instead of ``O(in·out)``.
* :func:`dense_forward` — the tensordict ``from_module``/``to_module`` idiom: the member
  parameters are one TensorDict with a leading population dimension and
  ``vmap(lambda p, x: with p.to_module(policy): policy(x))`` runs them (batched matmuls,
  memory-bound: every step reads ``M × |θ|`` weights).
* :func:`loop_forward` — a Python loop over the members (the reference/benchmark baseline).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from ..modules.policy import PolicyMLP
from .noise import NoiseLayout


def num_pairs(population_size: int) -> int:
    """Antithetic pairs of a population (the last one is a singleton when ``P`` is odd)."""
    if population_size < 2:
        raise ValueError(f"population_size must be >= 2, got {population_size}")
    return (population_size + 1) // 2


def member_range(population_size: int, pair_lo: int, pair_hi: int) -> range:
    """Member indices of pairs ``[pair_lo, pair_hi)``."""
    return range(2 * pair_lo, min(2 * pair_hi, population_size))


def member_signs(members: range, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """``(M,)`` antithetic signs ``+1`` / ``-1`` of these members."""
    m = torch.arange(members.start, members.stop)
    return (1 - 2 * (m % 2)).to(dtype)


def member_noise(pair_noise: TensorDictBase, layout: NoiseLayout, members: range, pair_lo: int) -> TensorDict:
    """Member-level noise (batch ``[M]``) from the noise of pairs ``pair_lo …``.

    Lowrank: ``u`` carries the antithetic sign, ``v`` is shared by the pair. Dense: every
    entry carries the sign.
    """
    idx = torch.arange(members.start, members.stop) // 2 - pair_lo
    signs = member_signs(members, next(iter(pair_noise.values(True, True))).dtype)
    sel = pair_noise[idx]
    out = TensorDict(batch_size=[len(members)])
    for key, t in sel.items(include_nested=True, leaves_only=True):
        if layout.mode == "dense" or key[-1] == "u":
            t = t * signs.view(-1, *([1] * (t.dim() - 1)))
        out.set(key, t.contiguous())
    return out


def perturbed_params(center: TensorDictBase, noise: TensorDictBase, layout: NoiseLayout, sigma: float) -> TensorDict:
    """Explicit member parameters ``θ + σ ε_m`` as one TensorDict, batch ``[M]``.

    Args:
        center: ``TensorDict.from_module(policy)`` (no batch dims).
        noise: member noise (:func:`member_noise`, signs included) or pair noise.
        sigma: perturbation scale σ.
    Returns:
        the stacked parameters, structure of ``center``, shapes ``(M, *shape)``.
    """
    n = noise.batch_size[0]
    out = center.detach().expand(n).clone()
    eps = dense_noise(noise, layout)
    for key, e in eps.items(include_nested=True, leaves_only=True):
        out.get(key).add_(e * sigma)
    return out


def dense_noise(noise: TensorDictBase, layout: NoiseLayout) -> TensorDictBase:
    """Noise in parameter structure (``layers.<k>.weight/bias``), batch ``[n]``: ``ε`` itself.

    For lowrank noise: ``ε_W = U V[:-1]ᵀ/√r``, ``ε_b = U V[-1]/√r`` (formed explicitly).
    """
    if layout.mode == "dense":
        return noise
    n = noise.batch_size[0]
    out = TensorDict(batch_size=[n])
    for k in range(len(layout.layer_shapes)):
        u, v = noise.get((str(k), "u")), noise.get((str(k), "v"))
        w = torch.bmm(u, v.transpose(1, 2)) * layout.scale  # (n, out, in+1)
        out.set(("layers", str(k), "weight"), w[..., :-1].contiguous())
        out.set(("layers", str(k), "bias"), w[..., -1].contiguous())
    return out


@torch.no_grad()
def weighted_noise_sum(
    pair_noise: TensorDictBase, coeffs: torch.Tensor, layout: NoiseLayout, like: TensorDictBase
) -> TensorDictBase:
    """``Σ_k c_k ε_k`` over pairs, in the structure of ``like`` (the center parameters).

    Accumulated pair by pair with exactly rounded elementwise ops (no BLAS reductions, no
    fused multiply-adds), so the result is bit-identical on every process and thread count.

    Args:
        pair_noise: pair noise, batch ``[K]``.
        coeffs: ``(K,)`` per-pair coefficients (e.g. ``w_+ - w_-``).
        layout: the noise layout.
        like: parameter TensorDict giving structure/dtype (e.g. the center).
    """
    acc = like.detach().clone().zero_()
    c = coeffs.to(torch.float64).tolist()
    if layout.mode == "dense":
        for key, eps in pair_noise.items(include_nested=True, leaves_only=True):
            a = acc.get(key)
            for j, cj in enumerate(c):
                a.add_(eps[j] * cj)
        return acc
    s = layout.scale
    for k in range(len(layout.layer_shapes)):
        u, v = pair_noise.get((str(k), "u")), pair_noise.get((str(k), "v"))
        aw, ab = acc.get(("layers", str(k), "weight")), acc.get(("layers", str(k), "bias"))
        for j, cj in enumerate(c):
            cs = cj * s
            for q in range(layout.rank):
                uj = u[j, :, q] * cs  # (out,)
                vj = v[j, :, q]  # (in+1,)
                aw.add_(uj[:, None] * vj[None, :-1])
                ab.add_(uj * vj[-1])
    return acc


# ------------------------------------------------------------------------ forward paths
def lowrank_factors(noise: TensorDictBase, layout: NoiseLayout, sigma: float) -> tuple[tuple[torch.Tensor, ...], ...]:
    """Member noise (lowrank keys, signs in ``u``) → per-layer ``(U, V, v)`` for
    :meth:`PolicyMLP.perturbed_forward`, batch dim first: ``U = σ/√r · u`` ``(M, out[, r])``,
    ``V = v[:-1]`` ``(M, in[, r])``, ``v = v[-1]`` ``(M[, r])`` (rank-1 factors squeezed)."""
    if layout.mode != "lowrank":
        raise ValueError("lowrank factors need perturbation='lowrank'")
    scale = sigma * layout.scale
    out = []
    for k in range(len(layout.layer_shapes)):
        u, v = noise.get((str(k), "u")), noise.get((str(k), "v"))
        U, V, vb = u * scale, v[:, :-1], v[:, -1]
        if layout.rank == 1:
            U, V, vb = U[..., 0], V[..., 0], vb[..., 0]
        out.append((U.contiguous(), V.contiguous(), vb.contiguous()))
    return tuple(out)


def lowrank_forward(
    policy: PolicyMLP, noise: TensorDictBase, obs: torch.Tensor, sigma: float, layout: NoiseLayout
) -> torch.Tensor:
    """Fused low-rank population forward (vmap over members, shared center matmul).

    Args:
        policy: the center network (its parameters are the center θ).
        noise: member noise (batch ``[M]``, lowrank keys, signs in ``u``).
        obs: ``(M, E, obs_dim)`` — ``E`` observations (episodes) per member.
        sigma: σ.
    Returns:
        ``(M, E, out_dim)`` raw outputs.
    """
    factors = lowrank_factors(noise, layout, sigma)
    return torch.vmap(policy.perturbed_forward, in_dims=(0, 0))(obs, factors)


def dense_forward(policy: PolicyMLP, params: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
    """vmap over stacked member parameters with ``to_module`` (tensordict's ensemble idiom).

    Args:
        params: member parameters, batch ``[M]`` (:func:`perturbed_params`).
        obs: ``(M, E, obs_dim)``.
    Returns:
        ``(M, E, out_dim)``.
    """

    def member(p, x):
        with p.to_module(policy):
            return policy(x)

    return torch.vmap(member, in_dims=(0, 0))(params, obs)


def loop_forward(policy: PolicyMLP, params: TensorDictBase, obs: torch.Tensor) -> torch.Tensor:
    """Python loop over members (reference and benchmark baseline); shapes as :func:`dense_forward`."""
    outs = []
    for m in range(params.batch_size[0]):
        with params[m].to_module(policy):
            outs.append(policy(obs[m]))
    return torch.stack(outs)


def population_policy(
    policy: PolicyMLP,
    noise: TensorDictBase,
    layout: NoiseLayout,
    sigma: float,
    episodes_per_member: int,
    path: str = "lowrank",
) -> Callable[[torch.Tensor], torch.Tensor]:
    """Policy callable for one batched env rollout of ``M`` members × ``E`` episodes.

    The returned function maps normalized observations ``(M·E, obs_dim)`` (member-major:
    row ``m·E + e``) to normalized actions ``(M·E, 6)`` clipped to ``[-1, 1]``.

    Args:
        noise: member noise (batch ``[M]``).
        path: ``"lowrank"`` (fused, lowrank layout only), ``"dense"`` (materialized member
            parameters + ``to_module`` vmap; any layout) or ``"loop"``.
    """
    m = noise.batch_size[0]
    e = int(episodes_per_member)
    if path == "lowrank":
        factors = lowrank_factors(noise, layout, sigma)
        fwd = torch.vmap(policy.perturbed_forward, in_dims=(0, 0))

        def act(obs: torch.Tensor) -> torch.Tensor:
            return fwd(obs.view(m, e, -1), factors).reshape(m * e, -1)[:, :6].clamp(-1.0, 1.0)

        return act
    center = TensorDict.from_module(policy).detach()
    params = perturbed_params(center, noise, layout, sigma)
    if path == "dense":

        def act(obs: torch.Tensor) -> torch.Tensor:
            return dense_forward(policy, params, obs.view(m, e, -1)).reshape(m * e, -1)[:, :6].clamp(-1.0, 1.0)

        return act
    if path == "loop":

        def act(obs: torch.Tensor) -> torch.Tensor:
            return loop_forward(policy, params, obs.view(m, e, -1)).reshape(m * e, -1)[:, :6].clamp(-1.0, 1.0)

        return act
    raise ValueError(f"unknown evaluation path {path!r} (use 'lowrank', 'dense' or 'loop')")


def count_flops_per_obs(policy: PolicyMLP) -> int:
    """Multiply-adds ×2 of one shared-weight forward pass per observation (for rooflines)."""
    return sum(2 * o * i for o, i in policy.layer_shapes())
