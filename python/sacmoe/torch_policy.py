"""A trained sacmoe actor as a plain `torch.nn.Module` (`model.policy_torch()`).

`forward(obs [B, obs_dim])` gives the deterministic action in the action space's units (the
mean through tanh, mapped into the box as stable-baselines3's `unscale_action` does), the same
as `model.predict(obs, deterministic=True)` to float rounding; `distribution(obs)` gives the
pre-squash Gaussian's mean and (clamped) log_std. Both modules are TorchScript-able and export
with `torch.onnx.export`, so a deployment needs torch alone: `torch.jit.script(policy).save(path)`.

The mixture is computed densely (every expert on every token, weighted by the gate, which is
zero off the token's top k); sacmoe's trainer gathers each expert's tokens instead. The two
are the same sum, so they agree to rounding.
"""

from typing import List, Tuple

import torch
from torch import nn

__all__ = ["MlpActor", "MoeActor", "from_state"]


class _Mlp(nn.Module):
    """Linear layers of the given sizes, ReLU between them (sacmoe's `Mlp`)."""

    def __init__(self, sizes: List[int]):
        super().__init__()
        self.layers = nn.ModuleList([nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:])])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = torch.relu(x)
        return x


class _SquashedActor(nn.Module):
    """What both actors share: their output split into the mean and the clamped log_std of
    the pre-squash Gaussian, and the deterministic action mapped into the action box."""

    def __init__(self, act_dim: int, low, high, log_std_min: float, log_std_max: float):
        super().__init__()
        self.act_dim = act_dim
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))

    def heads(self, out: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        a = self.act_dim
        return out[:, :a], out[:, a:].clamp(self.log_std_min, self.log_std_max)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        mean, _ = self.distribution(obs)
        return self.low + 0.5 * (torch.tanh(mean) + 1.0) * (self.high - self.low)


class MlpActor(_SquashedActor):
    """SAC's actor: an MLP (ReLU between layers) whose output is the mean and log_std."""

    def __init__(self, sizes: List[int], low, high, log_std_min: float, log_std_max: float):
        super().__init__(sizes[-1] // 2, low, high, log_std_min, log_std_max)
        self.net = _Mlp(sizes)

    def distribution(self, obs: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        return self.heads(self.net(obs))


class MoeActor(_SquashedActor):
    """SAC-MoE's actor: an encoder into `tokens` tokens of width `token_dim`, a router choosing
    `top_k` of `experts` per token (weighted by the renormalised or the softmax gate), the
    experts (`token_dim -> expert_hidden -> token_dim`, ReLU), and a linear head."""

    def __init__(
        self,
        encoder_sizes: List[int],
        tokens: int,
        token_dim: int,
        experts: int,
        top_k: int,
        expert_hidden: int,
        act_dim: int,
        router_reads_observation: bool,
        softmax_gate: bool,
        low,
        high,
        log_std_min: float,
        log_std_max: float,
    ):
        super().__init__(act_dim, low, high, log_std_min, log_std_max)
        self.encoder = _Mlp(encoder_sizes)
        self.tokens, self.token_dim, self.experts, self.top_k = tokens, token_dim, experts, top_k
        self.expert_hidden = expert_hidden
        self.router_reads_observation, self.softmax_gate = router_reads_observation, softmax_gate
        self.router = nn.Linear(encoder_sizes[0] if router_reads_observation else token_dim, experts)
        # All experts' first layers stacked along the output, their second layers side by side.
        self.expert_in = nn.Linear(token_dim, experts * expert_hidden)
        self.expert_out_weight = nn.Parameter(torch.zeros(token_dim, experts * expert_hidden))
        self.expert_out_bias = nn.Parameter(torch.zeros(experts, token_dim))
        self.head = nn.Linear(tokens * token_dim, 2 * act_dim)

    def gate(self, obs: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """The weights `[B T, E]` of each token's experts (zero off its top k)."""
        r_in = obs.repeat_interleave(self.tokens, 0) if self.router_reads_observation else h
        logits = self.router(r_in)
        top = logits.topk(self.top_k, dim=1).indices
        mask = torch.zeros_like(logits).scatter(1, top, 1.0)
        if self.softmax_gate:
            return torch.softmax(logits, dim=1) * mask
        return torch.softmax(logits.masked_fill(mask == 0, float("-inf")), dim=1)

    def distribution(self, obs: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        b = obs.shape[0]
        h = self.encoder(obs).reshape(-1, self.token_dim)
        w = self.gate(obs, h)
        n = h.shape[0]
        u = torch.relu(self.expert_in(h)).view(n, self.experts, self.expert_hidden)
        scaled = (u * w.unsqueeze(-1)).reshape(n, self.experts * self.expert_hidden)
        y = scaled @ self.expert_out_weight.t() + w @ self.expert_out_bias
        return self.heads(self.head(y.reshape(b, self.tokens * self.token_dim)))


def from_state(config, state, low, high):
    """The module of a run's `config` (its JSON as a dict) with the actor's parameters `state`
    (`[(name, array)]` in sacmoe's names) and the action bounds."""
    params = {name: torch.from_numpy(array.copy()) for name, array in state}
    sac = config["sac"]
    log_std = (sac["log_std_min"], sac["log_std_max"])

    def linears(prefix):
        n = sum(1 for k in params if k.startswith(prefix + ".") and k.endswith(".weight"))
        return [(params[f"{prefix}.{i}.weight"], params[f"{prefix}.{i}.bias"]) for i in range(n)]

    def load(layer, wb):
        with torch.no_grad():
            layer.weight.copy_(wb[0].reshape(layer.weight.shape))
            layer.bias.copy_(wb[1].reshape(layer.bias.shape))

    if config["algo"] != "sac-moe":
        layers = linears("actor")
        sizes = [layers[0][0].shape[1]] + [w.shape[0] for w, _ in layers]
        module = MlpActor(sizes, low, high, *log_std)
        for layer, wb in zip(module.net.layers, layers):
            load(layer, wb)
        return module.eval()
    moe = config["moe"]
    enc = linears("encoder")
    sizes = [enc[0][0].shape[1]] + [w.shape[0] for w, _ in enc]
    module = MoeActor(
        sizes,
        moe["tokens"],
        moe["token_dim"],
        moe["experts"],
        moe["top_k"],
        moe["expert_hidden"],
        params["head.bias"].numel() // 2,
        moe["router_input"] == "observation",
        moe["gate"] == "softmax",
        low,
        high,
        *log_std,
    )
    for layer, wb in zip(module.encoder.layers, enc):
        load(layer, wb)
    load(module.router, (params["router.weight"], params["router.bias"]))
    load(module.expert_in, (params["experts.0.weight"], params["experts.0.bias"]))
    load(module.head, (params["head.weight"], params["head.bias"]))
    with torch.no_grad():
        module.expert_out_weight.copy_(params["experts.1.weight"])
        module.expert_out_bias.copy_(params["experts.1.bias"].reshape(module.expert_out_bias.shape))
    return module.eval()
