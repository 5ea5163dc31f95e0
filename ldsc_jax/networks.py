"""Flax networks for the option learners (DDPG actor/critic, DQN Q-network)."""

from __future__ import annotations

from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

# DDPG paper (Lillicrap et al. 2016) / Deep Skill Chaining: final layer ~ U(-3e-3, 3e-3).
DDPG_FINAL_INIT_SCALE = 3e-3
ACTOR_NORMS = ("none", "layer", "batch")


def uniform_init(scale: float) -> nn.initializers.Initializer:
    """Initializer drawing from U(-scale, scale)."""

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -scale, scale)

    return init


class MLP(nn.Module):
    """ReLU MLP; the final layer (kernel and bias) is U(-s, s) when `final_init_scale=s` is given.

    `norm` normalises each hidden layer after its ReLU: "layer" (LayerNorm) or "batch"
    (BatchNorm: batch statistics when `train`, else the running averages; `mask` [B] leaves
    padded rows out of the statistics).
    """

    hidden: Sequence[int]
    out: int
    final_init_scale: float | None = None
    norm: str = "none"

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False, mask: jax.Array | None = None) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
            if self.norm == "layer":
                x = nn.LayerNorm()(x)
            elif self.norm == "batch":   # PyTorch's BatchNorm1d defaults (momentum 0.1, eps 1e-5)
                m = None if mask is None else jnp.broadcast_to(mask[..., None], x.shape)
                x = nn.BatchNorm(use_running_average=not train, momentum=0.9, epsilon=1e-5)(x, mask=m)
        if self.final_init_scale is None:
            return nn.Dense(self.out)(x)
        init = uniform_init(self.final_init_scale)
        return nn.Dense(self.out, kernel_init=init, bias_init=init)(x)


class Actor(nn.Module):
    """Deterministic policy obs -> tanh(MLP(obs)) in [-1, 1]^action_size.

    Deep Skill Chaining's actor normalises each hidden layer "to normalize the input to the
    tanh non-linearity" (BatchNorm after each ReLU); `norm` picks none, layer or batch.
    """

    action_size: int
    hidden: Sequence[int] = (400, 300)
    norm: str = "layer"

    @nn.compact
    def __call__(self, obs: jax.Array, train: bool = False, mask: jax.Array | None = None,
                 preactivation: bool = False) -> jax.Array:
        """tanh(z) with z = MLP(obs); z itself with `preactivation=True`."""
        z = MLP(self.hidden, self.action_size, DDPG_FINAL_INIT_SCALE, self.norm)(obs, train, mask)
        return z if preactivation else jnp.tanh(z)


class Critic(nn.Module):
    """Q(obs, action): obs -> hidden[0] ReLU, concat action -> hidden[1:] ReLU -> 1 (squeezed)."""

    hidden: Sequence[int] = (400, 300)

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = nn.relu(nn.Dense(self.hidden[0])(obs))
        x = jnp.concatenate([x, action], axis=-1)
        q = MLP(self.hidden[1:], 1, DDPG_FINAL_INIT_SCALE)(x)
        return q[..., 0]


class QNetwork(nn.Module):
    """Q-values obs -> hidden ReLU -> [n_actions]."""

    n_actions: int
    hidden: Sequence[int] = (32, 32)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, self.n_actions)(obs)


def mlp_layer_sizes(params: Any) -> tuple[int, ...]:
    """Output widths (hidden..., out) of the single MLP inside an Actor/QNetwork's params.

    Lets `greedy_action(params, obs)` / `q_values(params, obs)` rebuild their module from the
    parameters alone; shapes are static, so this is free under jit and vmap.
    """
    (mlp,) = params["params"].values()
    n_dense = sum(name.startswith("Dense_") for name in mlp)
    return tuple(mlp[f"Dense_{i}"]["kernel"].shape[-1] for i in range(n_dense))


def map_output_layer(params: Any, fn) -> Any:
    """`params` with the output layer of its single MLP replaced by `fn(layer)` (layer: the
    final Dense's {"kernel", "bias"})."""
    (name, mlp), = params["params"].items()
    last = f"Dense_{len(mlp_layer_sizes(params)) - 1}"
    return {**params, "params": {name: {**mlp, last: fn(mlp[last])}}}


def mlp_norm(params: Any) -> str:
    """The hidden-layer normalisation of the MLP inside an Actor's params ("none", "layer", "batch")."""
    (mlp,) = params["params"].values()
    if "LayerNorm_0" in mlp:
        return "layer"
    return "batch" if "BatchNorm_0" in mlp else "none"
