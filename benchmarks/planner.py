"""DMD-MPC planner benchmark on the 7-member ensemble (HalfCheetah-v5 sizes).

    python benchmarks/planner.py [--start-states 10000] [--candidates 100] [--horizon 15]

- ``round_seconds``: one planning round (``plan_rollout``) for ``start_states``
  x ``candidates`` x ``horizon`` on the learned-model env, with the SAC
  actor as the shift and its soft value as terminal cost;
- ``imagined_per_s``: model transitions of that round per second (candidates,
  the policy's nominal rollout and the final rollout of the optimised mean),
  beside ``bare_forward_per_s``: the bare batched ensemble forward (TS1 layout,
  plain ``torch.baddbmm``) on as many inputs, in the same run (target ratio
  >= 0.7);
- ``peak_memory_mb``: peak resident memory during the round (CPU) or peak
  allocated CUDA memory;
- ``online_latency_ms``: median latency of one online planning call for a
  single real state (100 candidates, horizon 15, one DMD iteration, same
  ensemble, policy shift and soft-value terminal cost);
  ``online_latency_previous_shift_ms`` the same with the classical
  previous-mean shift (no policy rollout); ``online_latency_5_iterations_ms``
  with the ``demorl`` preset's 5 iterations. Target <= 15 ms on CPU (one
  iteration).

The planner steps the model on tensors (``EnsembleModelEnv.step_tensors``)
and scores candidates with its default ``scoring="mean"``.

Prints the figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time

import torch
from bare import make_bare_forward
from provenance import provenance
from tensordict import TensorDict
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_demorl.data import random_transitions
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import SoftStateValue, make_sac_loss, make_sac_modules
from torchrl_demorl.planners import (
    CEMEliteUtility,
    DMDIterations,
    DMDMPCPlanner,
    EnsembleStepper,
)


def peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--start-states", type=int, default=10_000)
    parser.add_argument("--candidates", type=int, default=100)
    parser.add_argument("--horizon", type=int, default=15)
    parser.add_argument("--max-batch-elements", type=int, default=250_000)
    parser.add_argument("--latency-repeats", type=int, default=50)
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads (default: torch's)"
    )
    parser.add_argument(
        "--latency-only", action="store_true", help="skip the big round and the bare forward"
    )
    args = parser.parse_args()
    device = torch.device(args.device)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    # A briefly trained ensemble, so that rollouts stay in a realistic range.
    data = random_transitions("HalfCheetah-v5", 5000).to(device)
    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    ensemble = ProbabilisticEnsemble(obs_dim + act_dim, obs_dim + 1, device=device)
    world_model = WorldModel(
        ensemble, observation_dim=obs_dim, action_dim=act_dim, termination_fn="HalfCheetah-v5"
    )
    WorldModelTrainer(world_model, max_epochs=5).fit(data)
    real_env = TransformedEnv(GymEnv("HalfCheetah-v5", device=device), DoubleToFloat())
    model_env = EnsembleModelEnv.from_env(real_env, world_model)
    actor, qvalue = make_sac_modules(obs_dim, model_env.action_spec, device=device)
    loss, _ = make_sac_loss(actor, qvalue)
    planner = DMDMPCPlanner(
        env=model_env,
        policy=actor,
        value=SoftStateValue.from_sac_loss(loss),
        horizon=args.horizon,
        alpha=0.5,
        num_candidates=args.candidates,
        utility=CEMEliteUtility(elite_fraction=0.1),
        stepper=EnsembleStepper(model_env, max_batch_elements=args.max_batch_elements),
        device=device,
    )

    # --- One planning round over [B, M, H] ---------------------------------------
    round_figures: dict = {}
    if not args.latency_only:
        idx = torch.randint(len(data), (args.start_states,), device=device)
        start = TensorDict({"observation": data["observation"][idx].float()}, [args.start_states])
        planner.plan_rollout(start[:64])  # warm-up
        if device.type == "cuda":
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats(device)
        t0 = time.perf_counter()
        rollout, stats = planner.plan_rollout(start, return_stats=True)
        if device.type == "cuda":
            torch.cuda.synchronize()
        round_s = time.perf_counter() - t0
        peak_mb = peak_memory_mb(device)
        b, m, h = args.start_states, args.candidates, args.horizon
        transitions = b * m * h + 2 * b * h  # candidates + nominal policy rollout + final rollout

        # Bare limit: the same number of member-per-input forwards, already laid out.
        num_elites = ensemble.num_elites
        chunk = args.max_batch_elements - args.max_batch_elements % num_elites
        x = torch.randn(num_elites, chunk // num_elites, obs_dim + act_dim, device=device)
        bare_forward = make_bare_forward(ensemble, x, sample=False)

        bare_forward()
        repeats = max(1, transitions // chunk)
        t0 = time.perf_counter()
        for _ in range(repeats):
            bare_forward()
        if device.type == "cuda":
            torch.cuda.synchronize()
        bare_per_s = repeats * chunk / (time.perf_counter() - t0)

        round_figures = {
            "start_states": b,
            "candidates": m,
            "horizon": h,
            "round_seconds": round(round_s, 2),
            "imagined_per_s": round(transitions / round_s),
            "bare_forward_per_s": round(bare_per_s),
            "ratio_to_bare": round(transitions / round_s / bare_per_s, 3),
            "peak_memory_mb": round(peak_mb),
            "mean_improvement": round(float(stats["improvement"].mean()), 4),
            "valid_fraction": round(float(rollout["valid"].float().mean()), 4),
        }

    # --- Online latency: one real state -----------------------------------------
    def online_latency_ms(shift: str, optim_steps: int = 1) -> float:
        online = DMDMPCPlanner(
            env=model_env,
            policy=actor if shift == "policy" else None,
            value=SoftStateValue.from_sac_loss(loss),
            horizon=15,
            alpha=0.5,
            num_candidates=100,
            iterations=DMDIterations(steps=optim_steps),
            shift=shift,
            device=device,
        )
        state = TensorDict({"observation": data["observation"][0].float()}, [])
        latencies = []
        for i in range(args.latency_repeats + 5):
            t0 = time.perf_counter()
            online.planning(state)
            if device.type == "cuda":
                torch.cuda.synchronize()
            if i >= 5:
                latencies.append(time.perf_counter() - t0)
        return round(1000 * statistics.median(latencies), 2)

    result = {
        "benchmark": "planner",
        **round_figures,
        # M-DeMoRL's shift (the policy's own rollout first) and the classical DMD-MPC one.
        "online_latency_ms": online_latency_ms("policy"),
        "online_latency_previous_shift_ms": online_latency_ms("previous"),
        # the demorl preset's 5 DMD iterations (imagination setting; online use may take 1)
        "online_latency_5_iterations_ms": online_latency_ms("policy", optim_steps=5),
        "scoring": planner.stepper.scoring,
        "tensor_path": isinstance(planner.stepper, EnsembleStepper),
        "device": str(device),
        **provenance(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
