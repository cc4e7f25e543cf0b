"""SAC update throughput: the recipe's update step beside a bare PyTorch SAC update.

    python benchmarks/throughput.py [--obs-dim 17] [--act-dim 6] [--updates 300] [--compile]

Both sides use the same sizes (actor and two critics of 256 x 256, batch 256,
tanh-Gaussian policy, learned entropy coefficient, Polyak targets) and the
same batch. ``recipe_updates_per_s`` is ``recipes/utils.py``'s
``make_sac_update`` (``FusedSACLoss``, i.e. TorchRL's ``SACLoss`` with a
tensor-level forward, + ``SoftUpdate``, fused Adam);
``bare_updates_per_s`` is the same algorithm written with plain tensors,
``nn.Linear`` and fused Adam, the limit for this model size;
``torchrl_sacloss_updates_per_s`` (and ``..._vmap_...``) the same step on
TorchRL's ``SACLoss`` itself, critics in a loop (through ``vmap``). With ``--compile`` the recipe's step is
also measured under ``torch.compile`` (compile time excluded, reported).

Prints the figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from provenance import provenance
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
from utils import make_sac_update  # noqa: E402

from torchrl_demorl.objectives import make_sac_loss, make_sac_modules  # noqa: E402


def make_batch(n: int, obs_dim: int, act_dim: int) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim),
            "action": torch.rand(n, act_dim) * 2 - 1,
            "next": {
                "observation": torch.randn(n, obs_dim),
                "reward": torch.randn(n, 1),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
                "done": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def mlp(inp: int, out: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inp, hidden),
        nn.ReLU(),
        nn.Linear(hidden, hidden),
        nn.ReLU(),
        nn.Linear(hidden, out),
    )


class BareSAC:
    """SAC (two critics, automatic entropy, Polyak targets) in plain PyTorch."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, gamma: float = 0.99):
        self.actor = mlp(obs_dim, 2 * act_dim, hidden)
        self.critics = nn.ModuleList([mlp(obs_dim + act_dim, 1, hidden) for _ in range(2)])
        self.targets = nn.ModuleList([mlp(obs_dim + act_dim, 1, hidden) for _ in range(2)])
        self.targets.load_state_dict(self.critics.state_dict())
        self.log_alpha = torch.zeros((), requires_grad=True)
        self.target_entropy = -float(act_dim)
        self.gamma, self.tau = gamma, 0.005
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=3e-4, fused=True)
        self.opt_critic = torch.optim.Adam(self.critics.parameters(), lr=3e-4, fused=True)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=3e-4, fused=True)

    def sample(self, obs):
        loc, raw_scale = self.actor(obs).chunk(2, -1)
        scale = F.softplus(raw_scale) + 1e-4
        pre = loc + scale * torch.randn_like(loc)
        action = torch.tanh(pre)
        log_prob = (
            -0.5 * ((pre - loc) / scale).pow(2) - scale.log() - 0.5 * math.log(2 * math.pi)
        ).sum(-1) - (2 * (math.log(2) - pre - F.softplus(-2 * pre))).sum(-1)
        return action, log_prob

    def q(self, nets, obs, action):
        x = torch.cat([obs, action], -1)
        return torch.stack([net(x).squeeze(-1) for net in nets])

    def update(self, obs, action, reward, next_obs, terminated):
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_action, next_logp = self.sample(next_obs)
            target_q = self.q(self.targets, next_obs, next_action).min(0).values
            target = reward + self.gamma * (1 - terminated) * (target_q - alpha * next_logp)
        critic_loss = (self.q(self.critics, obs, action) - target).pow(2).mean(-1).sum()
        new_action, logp = self.sample(obs)
        for p in self.critics.parameters():
            p.requires_grad_(False)
        actor_loss = (alpha * logp - self.q(self.critics, obs, new_action).min(0).values).mean()
        for p in self.critics.parameters():
            p.requires_grad_(True)
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        for opt in (self.opt_actor, self.opt_critic, self.opt_alpha):
            opt.zero_grad(set_to_none=True)
        (critic_loss + actor_loss + alpha_loss).backward()
        for opt in (self.opt_actor, self.opt_critic, self.opt_alpha):
            opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(
                list(self.targets.parameters()), list(self.critics.parameters()), self.tau
            )


def rate(fn, updates: int) -> float:
    for _ in range(20):
        fn()
    start = time.perf_counter()
    for _ in range(updates):
        fn()
    return updates / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--act-dim", type=int, default=6)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--compile", action="store_true")
    args = parser.parse_args()
    torch.manual_seed(0)
    batch = make_batch(args.batch_size, args.obs_dim, args.act_dim)

    spec = Bounded(-1.0, 1.0, shape=(args.act_dim,))
    actor, qvalue = make_sac_modules(args.obs_dim, spec)

    def recipe_step(*, fused: bool = True, vmap: bool = False, compile: bool = False):
        """The recipe's update (recipes/utils.py's make_sac_update) on a fresh loss."""
        loss, target_updater = make_sac_loss(actor, qvalue, fused=fused, deactivate_vmap=not vmap)
        opts = {
            "actor": torch.optim.Adam(
                loss.actor_network_params.values(True, True), lr=3e-4, fused=True
            ),
            "qvalue": torch.optim.Adam(
                loss.qvalue_network_params.values(True, True), lr=3e-4, fused=True
            ),
            "alpha": torch.optim.Adam([loss.log_alpha], lr=3e-4, fused=True),
        }
        return make_sac_update(loss, target_updater, opts, compile=compile)

    step = recipe_step()  # the recipe's default: FusedSACLoss, compile=false
    recipe = rate(lambda: step(batch), args.updates)
    torchrl_step = recipe_step(fused=False)  # TorchRL's SACLoss itself, critics in a loop
    torchrl_loss = rate(lambda: torchrl_step(batch), args.updates)
    vmap_step = recipe_step(fused=False, vmap=True)
    torchrl_vmap = rate(lambda: vmap_step(batch), args.updates)

    bare_sac = BareSAC(args.obs_dim, args.act_dim)
    tensors = (
        batch["observation"],
        batch["action"],
        batch["next", "reward"].squeeze(-1),
        batch["next", "observation"],
        batch["next", "terminated"].squeeze(-1).float(),
    )
    bare = rate(lambda: bare_sac.update(*tensors), args.updates)
    result = {
        "benchmark": "throughput",
        "obs_dim": args.obs_dim,
        "act_dim": args.act_dim,
        "batch_size": args.batch_size,
        "recipe_updates_per_s": round(recipe, 1),
        "torchrl_sacloss_updates_per_s": round(torchrl_loss, 1),
        "torchrl_sacloss_vmap_updates_per_s": round(torchrl_vmap, 1),
        "bare_updates_per_s": round(bare, 1),
        "ratio_to_bare": round(recipe / bare, 3),
    }
    if args.compile:
        compiled_step = recipe_step(compile=True)
        t0 = time.perf_counter()
        compiled_step(batch)
        result["compile_seconds"] = round(time.perf_counter() - t0, 1)
        result["recipe_compiled_updates_per_s"] = round(
            rate(lambda: compiled_step(batch), args.updates), 1
        )
        result["compiled_ratio_to_bare"] = round(result["recipe_compiled_updates_per_s"] / bare, 3)
    result.update(provenance())
    print(json.dumps(result))


if __name__ == "__main__":
    main()
