"""Where an online plan's time goes (issue 20 item 4): a diagnostic beside the online sweep.

    python benchmarks/results/planner_budget/online_h15/profile_online.py [--repeats 30]

HalfCheetah-v5, the sweep's model fit (``benchmarks/planner_gain.py``'s cache, seed 0), the
untrained actor, one real state, H = 15, one thread. For the reference planner (100 x 5
iterations) and ``n25`` (25 x 5): the median latency of ``planner.planning`` eager and with the
model's layers under ``torch.compile`` (``ProbabilisticEnsemble.compile_layers``), the median
time of one model step (``EnsembleModelEnv.step_tensors``) on the candidates' batch and of
its bare ``baddbmm`` forward, and the number of model steps a plan makes one after another
(``iterations x H`` for the candidates, plus the policy's and the plan's rollouts). Prints one
JSON line per row.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

ROOT = Path(__file__).resolve().parents[4]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]
import planner_budget as pg  # noqa: E402

from torchrl_demorl.envs import EnsembleModelEnv  # noqa: E402


def median_ms(fn, repeats: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


@torch.no_grad()
def measure(planner, model_env, obs, m: int, act_dim: int, repeats: int):
    """Plan latency, one model step on ``m`` candidates, and its bare forward (ms)."""
    state = TensorDict({"observation": obs}, [])
    plan_ms = median_ms(lambda: planner.planning(state), repeats)
    x, a = obs.expand(m, -1).clone(), torch.zeros(m, act_dim)
    member = torch.zeros(m, dtype=torch.long)
    step_ms = median_ms(
        lambda: model_env.step_tensors(x, a, member=member, scoring="mean"), 20 * repeats
    )
    ensemble = model_env.world_model.ensemble
    slot = int(ensemble.elites[0])  # one elite: every candidate of one state on its elite
    weights = [w[slot : slot + 1].detach() for w in ensemble.weights]
    biases = [b[slot : slot + 1].detach() for b in ensemble.biases]
    inputs = torch.randn(1, m, weights[0].shape[-2])

    def bare():
        hidden = inputs
        for i, (w, b) in enumerate(zip(weights, biases)):
            hidden = torch.baddbmm(b, hidden, w)
            if i < len(weights) - 1:
                hidden = torch.nn.functional.silu(hidden)
        return hidden

    return plan_ms, step_ms, median_ms(bare, 20 * repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--cache", type=Path, default=Path("/tmp/planner_gain_cache"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    env_id, horizon = "HalfCheetah-v5", pg.BUDGET_ONLINE_HORIZON
    world_model, data, _ = pg.fit_world_model(env_id, transitions=5000, seed=0, cache=args.cache)
    model_env = EnsembleModelEnv.from_env(
        TransformedEnv(GymEnv(env_id), DoubleToFloat()), world_model
    )
    obs = data["observation"][0].float()
    loss = pg.make_loss(env_id, obs.shape[-1], model_env.action_spec, "untrained", 0)
    base = pg.preset_planner_settings("demorl")
    ensemble = world_model.ensemble
    act_dim = model_env.action_spec.shape[-1]
    for compiled in (False, True):
        if compiled:
            ensemble.compile_layers()
        for name, delta in (("reference", {}), ("n25", {"num_candidates": 25})):
            settings = {**base, **delta}
            planner = pg.make_planner(model_env, loss, settings, horizon=horizon, seed=0)
            plan_ms, step_ms, bare_ms = measure(
                planner, model_env, obs, settings["num_candidates"], act_dim, args.repeats
            )
            sequential = settings["optim_steps"] * horizon + 2 * horizon
            row = {
                "variant": name,
                "compiled_layers": compiled,
                "online_latency_ms": round(plan_ms, 2),
                "sequential_model_steps": sequential,
                "model_step_ms": round(step_ms, 4),
                "bare_forward_ms": round(bare_ms, 4),
                "sequential_steps_x_model_step_ms": round(sequential * step_ms, 2),
                "load_average_1min": os.getloadavg()[0],
            }
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
