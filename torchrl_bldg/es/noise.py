"""Seeds and perturbation noise of the ES population, regenerated from integers (never shipped).

Seeds
-----
Every random draw of a generation is a pure function of ``(run seed, stream, generation,
index)`` through :func:`derive_seed` (SplitMix64 mixing): pair ``k`` of generation ``g`` uses
``derive_seed(seed, NOISE_STREAM, g, k)``; the generation's training cases use
``derive_seed(seed, CASES_STREAM, g)``. Any process (the driver, a Ray actor, a resumed run)
regenerates the same noise and cases from those integers alone.

Perturbation distributions (σ is applied by the caller)
------------------------------------------------------
``"dense"`` — the OpenAI-ES distribution: every parameter gets an i.i.d. ``N(0, 1)`` entry.

``"lowrank"`` (rank ``r``) — for every linear layer ``k`` with augmented matrix
``[W_k | b_k] ∈ R^{out×(in+1)}``, ``ε_k = U_k V_kᵀ / √r`` with ``U_k ∈ R^{out×r}``,
``V_k ∈ R^{(in+1)×r}`` i.i.d. ``N(0, 1)`` (the last row of ``V_k`` perturbs the bias). Every
entry of ``ε`` has mean 0, variance 1, zero correlation with every other entry
(``E[vec ε vec εᵀ] = I``, as for the dense distribution) and zero third moments. The ES
update uses exactly the ``ε`` that was evaluated (``Σ_i w_i ε_i``, formed from the factors),
so the estimator is the standard antithetic ES estimator *for this distribution*; for a
quadratic objective its expectation is the true gradient (tested).

Noise tensors of a set of pairs are one :class:`~tensordict.TensorDict` with a leading pair
dimension whose leaves are views of one ``(K, size)`` buffer: lowrank keys ``("<k>", "u")``
``(K, out, r)`` and ``("<k>", "v")`` ``(K, in+1, r)``; dense keys
``("layers", "<k>", "weight")`` ``(K, out, in)`` and ``("layers", "<k>", "bias")`` ``(K, out)``
(the structure of ``TensorDict.from_module(policy)``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict

_MASK64 = (1 << 64) - 1
NOISE_STREAM: int = 0x6E6F697365  # "noise"
CASES_STREAM: int = 0x6361736573  # "cases"
PERTURBATIONS: tuple[str, ...] = ("lowrank", "dense")


def _splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def derive_seed(*keys: int) -> int:
    """Deterministic 63-bit seed from a sequence of integers (order matters)."""
    h = 0x243F6A8885A308D3
    for k in keys:
        h = _splitmix64(h ^ (int(k) & _MASK64))
    return h & ((1 << 63) - 1)


def pair_seeds(seed: int, generation: int, pairs: Sequence[int] | range) -> list[int]:
    """Noise seeds of the given antithetic pairs of ``generation``."""
    return [derive_seed(seed, NOISE_STREAM, generation, k) for k in pairs]


def cases_generator(seed: int, generation: int) -> torch.Generator:
    """A fresh ``torch.Generator`` for the training cases (days, DR events) of ``generation``."""
    return torch.Generator().manual_seed(derive_seed(seed, CASES_STREAM, generation))


@dataclass(frozen=True)
class NoiseLayout:
    """Where each noise tensor lives in a pair's flat standard-normal vector.

    Args:
        mode: ``"lowrank"`` or ``"dense"``.
        rank: ``r`` of the lowrank factors (ignored for dense).
        layer_shapes: ``[(out_k, in_k)]`` of the policy's linear layers, input to output.
    """

    mode: str
    rank: int
    layer_shapes: tuple[tuple[int, int], ...]

    def __post_init__(self) -> None:
        if self.mode not in PERTURBATIONS:
            raise ValueError(f"perturbation must be one of {PERTURBATIONS}, got {self.mode!r}")
        if self.mode == "lowrank" and self.rank < 1:
            raise ValueError(f"lowrank perturbation needs rank >= 1, got {self.rank}")

    def entries(self) -> list[tuple[tuple[str, ...], tuple[int, ...]]]:
        """``[(key, shape)]`` in flat-buffer order."""
        out: list[tuple[tuple[str, ...], tuple[int, ...]]] = []
        for k, (o, i) in enumerate(self.layer_shapes):
            if self.mode == "lowrank":
                out.append(((str(k), "u"), (o, self.rank)))
                out.append(((str(k), "v"), (i + 1, self.rank)))
            else:
                out.append((("layers", str(k), "weight"), (o, i)))
                out.append((("layers", str(k), "bias"), (o,)))
        return out

    @property
    def size(self) -> int:
        """Standard normals per pair."""
        return sum(math.prod(s) for _, s in self.entries())

    @property
    def scale(self) -> float:
        """Factor that turns the stored factors into unit-variance entries: ``1/√r`` (lowrank) or 1."""
        return 1.0 / math.sqrt(self.rank) if self.mode == "lowrank" else 1.0

    def generate(self, seeds: Sequence[int], dtype: torch.dtype = torch.float32) -> TensorDict:
        """Standard-normal noise of the pairs with these seeds: TensorDict, batch ``[len(seeds)]``.

        Pair ``j`` is ``torch.randn(size, generator=Generator(seeds[j]))`` split into the
        entries, so it does not depend on which other pairs are generated with it.
        """
        n, size = len(seeds), self.size
        flat = torch.empty(n, size, dtype=dtype)
        for j, s in enumerate(seeds):
            flat[j] = torch.randn(size, generator=torch.Generator().manual_seed(int(s)), dtype=dtype)
        return self.unflatten(flat)

    def unflatten(self, flat: torch.Tensor) -> TensorDict:
        """``(K, size)`` buffer → TensorDict of views, batch ``[K]``."""
        n = flat.shape[0]
        td = TensorDict(batch_size=[n])
        off = 0
        for key, shape in self.entries():
            size = math.prod(shape)
            td.set(key, flat[:, off : off + size].view(n, *shape))
            off += size
        return td
