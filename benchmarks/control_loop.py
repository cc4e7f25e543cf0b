"""Period jitter of the acting side at 500 Hz, with the learner off and training beside it.

    python benchmarks/control_loop.py --seconds 25

Starts the reference robot server (``torchrl_demorl.robots.link.server``, the
Leg2R MuJoCo model at 500 Hz in real time), then, for each condition, a fresh
acting process (``run_acting_loop``: SAC's 256x256 actor through TorchRL's
``GymEnv`` over the UDP link, every transition to the disk log) for
``--seconds``:

- ``training_off``: this process only waits.
- ``training_on``: this process runs ``recipes/hil.py``'s ``Learner`` beside it,
  built by the recipe's own factories (``task=leg2r_link preset=demorl``): the log
  read into ``D_ENV``, world-model fits and DMD-MPC imagination (at most half the
  learner's time), SAC updates, weights published every 0.5 s.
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

from hil import Learner  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from run_files import Progress  # noqa: E402
from utils import (  # noqa: E402
    make_mixed_buffer,
    make_model_based,
    make_sac,
    make_sac_update,
)

from torchrl_demorl.data import DiskTransitionReader, make_transition_buffer  # noqa: E402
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
                f"preset.utd_ratio={args.utd_ratio}",
                f"model.max_seconds={args.model_seconds}",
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
    figures = {}
    if train:
        learner = Learner(
            cfg,
            reader=DiskTransitionReader(log_path),
            real_buffer=(real_buffer := make_transition_buffer(cfg.task.buffer_size)),
            mb=(mb := make_model_based(cfg, spec, actor, loss, device, real_buffer)),
            **dict(zip(("mixed", "real_ratio"), make_mixed_buffer(cfg, real_buffer, mb))),
            sac_update=make_sac_update(loss, target_updater, optimizers),
            actor=actor,
            weights=weights,
            progress=(progress := Progress()),
            device=device,
        )
        while acting.is_alive():
            if not learner.step():
                time.sleep(0.005)
        figures = {
            "updates": progress.updates,
            "model_rounds": learner.model_rounds,
            "seconds": {k: round(v, 1) for k, v in progress.timers.items()},
        }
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
        out["learner"] = figures
    print(name, json.dumps(out), flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=25.0, help="per condition")
    parser.add_argument("--random-steps", type=int, default=250, help="before learning starts")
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
