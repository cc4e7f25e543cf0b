"""Period jitter of the acting side at 500 Hz, with the learner off and training beside it.

    python benchmarks/control_loop.py --seconds 25

Starts the reference robot server (``torchrl_demorl.robots.link.server``, the
Leg2R MuJoCo model at 500 Hz in real time), then, for each condition, a fresh
acting process (``run_acting_loop``: SAC's 256x256 actor through TorchRL's
``GymEnv`` over the UDP link, every transition to the disk log) for
``--seconds``:

- ``training_off``: this process only waits.
- ``training_on``: this process runs ``recipes/hil.py``'s learner beside it, built
  by the recipe's own factories (``task=leg2r_link preset=demorl``): the log read
  into ``D_ENV``, world-model fits and DMD-MPC imagination every 250 new real
  steps, SAC updates without pause, weights published every 0.5 s.
- ``training_on_nice10``: the same with the learner at niceness +10, as the
  recipe runs it (``task.link.learner_nice``).

Jitter is ``|interval - 2 ms|`` between consecutive action starts, intervals that
hold an episode reset left out. Prints its figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import torch
from provenance import provenance
from torch import multiprocessing as mp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

from hydra import compose, initialize_config_dir  # noqa: E402
from utils import make_mixed_buffer, make_model_based, make_sac, make_sac_update  # noqa: E402

from torchrl_demorl.data import (  # noqa: E402
    TRANSITION_KEYS,
    DiskTransitionReader,
    make_transition_buffer,
)
from torchrl_demorl.robots.link import start_server_process  # noqa: E402
from torchrl_demorl.robots.link.acting import SharedPolicyWeights, run_acting_loop  # noqa: E402
from torchrl_demorl.robots.link.client import make_leg2r_link_torchrl_env  # noqa: E402

PERIOD = 0.002
FIGURES = ("jitter_p50_ms", "jitter_p99_ms", "jitter_max_ms", "interval_mean_ms", "late_fraction")


def config(args):
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        return compose(
            "config",
            overrides=[
                "task=leg2r_link",
                "preset=demorl",
                f"task.init_random_steps={args.random_steps}",
                f"task.utd_ratio={args.utd_ratio}",
                f"task.model_max_seconds={args.model_seconds}",
            ],
        )


def run_condition(name, args, cfg, server, *, train: bool, nice: int) -> dict:
    device = torch.device("cpu")
    from torchrl.envs import DoubleToFloat, TransformedEnv

    spec = TransformedEnv(make_leg2r_link_torchrl_env(port=server.port), DoubleToFloat())
    actor, loss, target_updater, optimizers = make_sac(cfg, spec, device)
    ctx = mp.get_context("spawn")
    acting_policy = __import__("copy").deepcopy(actor)
    weights = SharedPolicyWeights(acting_policy, context=ctx)
    log_path = Path(tempfile.mkdtemp()) / name
    results = ctx.Queue()
    factory = functools.partial(
        make_leg2r_link_torchrl_env, port=server.port, timeout=0.5, max_episode_steps=1000
    )
    acting = ctx.Process(
        target=run_acting_loop,
        args=(factory, acting_policy),
        kwargs=dict(
            log_path=log_path,
            capacity=100_000,
            total_steps=10**9,
            random_steps=args.random_steps,
            weights=weights,
            result_queue=results,
            max_seconds=args.seconds,
            period=PERIOD,
            threads=1,
        ),
        daemon=True,
    )
    acting.start()
    niceness = os.nice(0)
    if nice:
        os.nice(nice)  # after the spawn: the acting process keeps its priority
    learner = {"updates": 0, "model_fits": 0, "imagined": 0, "weight_publications": 0}
    if train:
        sac_update = make_sac_update(loss, target_updater, optimizers)
        real_buffer = make_transition_buffer(cfg.task.buffer_size, device=device)
        mb = make_model_based(cfg, spec, actor, loss, real_buffer, device)
        mixed, _ = make_mixed_buffer(cfg, real_buffer, mb)
        reader = DiskTransitionReader(log_path)
        last_fit, last_publish = 0, time.monotonic()
        while acting.is_alive():
            new = reader.read_new()
            if len(new):
                real_buffer.extend(new.select(*TRANSITION_KEYS))
            steps = reader.position
            if steps < args.random_steps:
                time.sleep(0.01)
                continue
            if steps - last_fit >= cfg.task.model_train_every:
                mb.trainer.fit(real_buffer)
                mb.collector.set_epoch(0)
                imagined = mb.collector.next_batch()
                mb.imagined_buffer.extend(imagined)
                learner["model_fits"] += 1
                learner["imagined"] += imagined.numel()
                last_fit = steps
            for _ in range(cfg.task.link.updates_per_round):
                sac_update(mixed.sample())
                learner["updates"] += 1
            if time.monotonic() - last_publish > cfg.task.link.weight_sync_seconds:
                weights.publish(actor)
                learner["weight_publications"] += 1
                last_publish = time.monotonic()
    result = results.get(timeout=args.seconds + 600)
    acting.join(timeout=30)
    out = {k: round(result[k], 4) for k in FIGURES if k in result}
    out.update(
        steps=result["steps"],
        episodes=result["episodes"],
        weight_updates=result["weight_updates"],
        error=result["error"],
        round_trip=result.get("round_trip"),
        learner_niceness=niceness + nice,
    )
    if train:
        out["learner"] = learner
    print(name, json.dumps(out), flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=25.0, help="per condition")
    parser.add_argument("--random-steps", type=int, default=1000)
    parser.add_argument("--utd-ratio", type=int, default=20)
    parser.add_argument("--model-seconds", type=float, default=10.0, help="cap per model fit")
    parser.add_argument(
        "--conditions",
        nargs="+",
        default=["training_off", "training_on", "training_on_nice10"],
        choices=["training_off", "training_on", "training_on_nice10"],
    )
    args = parser.parse_args()
    if "training_on_nice10" in args.conditions:  # niceness only goes up: last
        args.conditions = [c for c in args.conditions if c != "training_on_nice10"]
        args.conditions.append("training_on_nice10")
    cfg = config(args)
    load_before = os.getloadavg()
    figures = {}
    with start_server_process(max_duration=10 * args.seconds + 300, idle_exit=60.0) as server:
        for name in args.conditions:
            figures[name] = run_condition(
                name,
                args,
                cfg,
                server,
                train=name != "training_off",
                nice=10 if name.endswith("nice10") else 0,
            )
        server_stats = server.stop()
    result = {
        "benchmark": "control_loop",
        "control_hz": round(1 / PERIOD),
        "seconds_per_condition": args.seconds,
        **figures,
        "server": {k: server_stats[k] for k in ("ticks", "overruns", "max_lateness_ms")}
        if server_stats
        else None,
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
    }
    result.update(provenance())
    print(json.dumps(result))


if __name__ == "__main__":
    main()
