"""How long the planner takes (``planner_budget.py``'s timing), beside the bare forward.

:func:`budget_timing`: seconds per start state of a planning round at one and two threads;
:func:`online_latencies`: one online plan (one state, one thread, as ``act_with_planner``).
Each beside :func:`bare.make_bare_forward` (the elites' MLP as plain ``torch.baddbmm``) on as
many inputs as the plan's model steps: a ``ratio_to_bare`` near 1 is compute-bound.
:func:`online_profile`: an online plan against its chain of sequential model steps, one model
step against its bare forward.
"""

from __future__ import annotations

import functools
import json
import os
import statistics
import time

import torch
from bare import make_bare_forward
from planner_gain_setup import make_planner
from tensordict import TensorDict


def online_latency_ms(model_env, loss, settings, observation, *, horizon, seed, repeats=30):
    """Median ms of one online plan (``planner.planning``: one real state, as ``act_with_planner``)."""
    planner = make_planner(model_env, loss, settings, horizon=horizon, seed=seed)
    state = TensorDict({"observation": observation}, [])
    latencies = []
    for i in range(repeats + 5):
        t0 = time.perf_counter()
        planner.planning(state)
        if i >= 5:
            latencies.append(time.perf_counter() - t0)
    return 1000 * statistics.median(latencies)


def budget_timing(
    model_env, loss, observations, variants: dict[str, dict], *, horizon, seed, online_horizon=15
):
    """Seconds per start state of a planning round at 1 and 2 threads, beside a bare forward.

    The bare forward is :func:`bare.make_bare_forward` (the elites' MLP as plain
    ``torch.baddbmm``, the planner's ensemble-layer shapes) on as many inputs as the
    round's model steps (candidates, the policy's and the plan's rollouts: ``model_steps
    + 2 H`` per start state), in chunks of the planner's ``max_batch_elements``. At one
    thread also the online latency (:func:`online_latency_ms`, horizon ``online_horizon``).
    """
    ensemble = model_env.world_model.ensemble
    n = observations.shape[0]
    start = TensorDict({"observation": observations}, [n])
    weights = [w[ensemble.elites] for w in ensemble.weights]
    flops_per_input = sum(2 * w.shape[-2] * w.shape[-1] for w in weights)
    e, fan_in = len(ensemble.elites), weights[0].shape[-2]
    out = []
    threads_before = torch.get_num_threads()
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for name, settings in variants.items():
            planner = make_planner(model_env, loss, settings, horizon=horizon, seed=seed)
            _, stats = planner.plan_rollout(start[:16], return_stats=True)  # warm-up
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                _, stats = planner.plan_rollout(start, return_stats=True)
                times.append(time.perf_counter() - t0)
            steps = float(stats["model_steps"].double().mean()) + 2 * horizon
            cap = settings.get("max_batch_elements") or 200_000
            chunk = min(cap - cap % e, int(steps * n) - int(steps * n) % e) or e
            bare = make_bare_forward(ensemble, torch.randn(e, chunk // e, fan_in), sample=False)
            bare()
            repeats = max(1, round(steps * n / chunk))
            bare_times = []
            for _ in range(3):
                t0 = time.perf_counter()
                for _ in range(repeats):
                    bare()
                bare_times.append((time.perf_counter() - t0) / (repeats * chunk))
            per_input = min(bare_times)
            round_s = min(times) / n
            row = {
                "variant": name,
                "threads": threads,
                "model_steps_per_state": steps,
                "seconds_per_state": round_s,
                "bare_seconds_per_state": per_input * steps,
                "ratio_to_bare": per_input * steps / round_s,
                "bare_gflops": flops_per_input / per_input / 1e9,
                "planner_gflops": flops_per_input * steps / round_s / 1e9,
                # other jobs on the machine: the figures are only as good as this is low
                "load_average_1min": os.getloadavg()[0],
            }
            if threads == 1 and online_horizon:
                row["online_horizon"] = online_horizon
                row["online_latency_ms"] = online_latency_ms(
                    model_env, loss, settings, observations[0], horizon=online_horizon, seed=seed
                )
            out.append(row)
            print(json.dumps(out[-1]), flush=True)
    torch.set_num_threads(threads_before)
    return out


def online_latencies(
    model_env, loss, observation, variants: dict[str, dict], *, horizon, seed, repeats=30
) -> list[dict]:
    """Each variant's online plan latency (one state, one thread) beside its FLOP limit.

    The limit is :func:`bare.make_bare_forward` (the elites' MLP as plain ``torch.baddbmm``)
    on as many inputs as the plan's model steps plus the policy's and the plan's rollouts
    (``model_steps + 2 H``), one forward of all of them, timed in the same process (the
    median of ``repeats``). ``ratio_to_bare`` near 1: the plan is compute-bound.
    """
    ensemble = model_env.world_model.ensemble
    weights = [w[ensemble.elites] for w in ensemble.weights]
    flops_per_input = sum(2 * w.shape[-2] * w.shape[-1] for w in weights)
    e, fan_in = len(ensemble.elites), weights[0].shape[-2]
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    out = []
    for name, settings in variants.items():
        planner = make_planner(model_env, loss, settings, horizon=horizon, seed=seed)
        start = TensorDict({"observation": observation[None]}, [1])
        _, stats = planner.plan_rollout(start, return_stats=True)
        steps = float(stats["model_steps"].double().mean()) + 2 * horizon
        ms = online_latency_ms(
            model_env, loss, settings, observation, horizon=horizon, seed=seed, repeats=repeats
        )
        inputs = max(e, int(steps) - int(steps) % e)
        bare = make_bare_forward(ensemble, torch.randn(e, inputs // e, fan_in), sample=False)
        for _ in range(5):
            bare()
        bare_times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            bare()
            bare_times.append(time.perf_counter() - t0)
        bare_ms = 1000 * statistics.median(bare_times)
        row = {
            "variant": name,
            "threads": 1,
            "horizon": horizon,
            "model_steps_per_plan": steps,
            "online_latency_ms": ms,
            "bare_ms": bare_ms,
            "ratio_to_bare": bare_ms / ms,
            "planner_gflops": flops_per_input * steps / ms / 1e6,
            "load_average_1min": os.getloadavg()[0],
        }
        out.append(row)
        print(json.dumps(row), flush=True)
    torch.set_num_threads(threads_before)
    return out


def _median_ms(fn, repeats: int) -> float:
    """Median ms of ``fn()`` over ``repeats`` calls after 5 warm-ups."""
    for _ in range(5):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


@torch.no_grad()
def online_profile(
    model_env, loss, observation, variants: dict[str, dict], *, horizon, seed, repeats=30
) -> list[dict]:
    """Where an online plan's time goes: per variant, eager and then with the model's layers
    under ``torch.compile`` (:meth:`ProbabilisticEnsemble.compile_layers`, left on afterwards).

    One thread. The plan's median latency (:func:`online_latency_ms`); the median of one model
    step (``EnsembleModelEnv.step_tensors``, every candidate on one elite, as a planner's
    candidates of one state) on the candidates' batch, and of its bare forward
    (:func:`bare.make_bare_forward` on that one elite); and the model steps a plan makes one
    after another (``iterations x H`` for the candidates, plus the policy's and the plan's
    rollouts), times the step's cost.
    """
    ensemble = model_env.world_model.ensemble
    act_dim = model_env.action_spec.shape[-1]
    fan_in = ensemble.weights[0].shape[-2]
    threads_before = torch.get_num_threads()
    torch.set_num_threads(1)
    out = []
    for compiled in (False, True):
        if compiled:
            ensemble.compile_layers()
        for name, settings in variants.items():
            m = settings["num_candidates"]
            plan_ms = online_latency_ms(
                model_env, loss, settings, observation, horizon=horizon, seed=seed, repeats=repeats
            )
            x, a = observation.expand(m, -1).clone(), torch.zeros(m, act_dim)
            member = torch.zeros(m, dtype=torch.long)
            step = functools.partial(model_env.step_tensors, x, a, member=member, scoring="mean")
            step_ms = _median_ms(step, 20 * repeats)
            bare = make_bare_forward(
                ensemble, torch.randn(1, m, fan_in), sample=False, members=ensemble.elites[:1]
            )
            bare_ms = _median_ms(bare, 20 * repeats)
            sequential = settings["iterations"]["steps"] * horizon + 2 * horizon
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
            out.append(row)
            print(json.dumps(row), flush=True)
    torch.set_num_threads(threads_before)
    return out
