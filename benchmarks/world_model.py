"""World-model benchmark: accuracy and fit time on HalfCheetah-v5, imagination throughput.

    python benchmarks/world_model.py [--transitions 20000] [--device cpu]

Collects ``--transitions`` HalfCheetah-v5 transitions with uniformly random
actions, fits the default ensemble (7 members, 5 elites, 4 x 200 SiLU) on 80%
and reports on the other 20%. The fit uses Adam at ``--lr 3e-3`` (the
library default is MBPO's 1e-3, which needs about twice the epochs to reach
the same error: 0.0235 after 121 s on 2 cores) and stops at
``--max-seconds 50`` if early stopping has not ended it before.

- ``heldout_mse``: MSE of the elites' mean prediction on normalised
  ``[delta_obs, reward]`` targets (1.0 = explains nothing; target <= 0.03);
- ``fit_seconds`` (target < 60 s on 2 cores);
- ``imagined_per_s``: TS1 transitions per second of ``WorldModel.predict`` on
  100,000 (observation, action) pairs, beside ``bare_bmm_per_s``, the same
  member-per-input forward written as plain ``torch.baddbmm`` calls on a batch
  already laid out as ``[elites, N / elites]`` (target ratio >= 0.8);
- with ``--compile``: ``imagined_compiled_per_s``, the same prediction with
  the ensemble's layer stack under ``torch.compile``
  (:meth:`ProbabilisticEnsemble.compile_layers`), first call excluded.

Prints the figures last as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import torch
from bare import make_bare_forward
from provenance import provenance

from torchrl_demorl.data import random_transitions
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--transitions", type=int, default=20000)
    parser.add_argument("--pairs", type=int, default=100_000)
    parser.add_argument("--max-seconds", type=float, default=50.0)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--compile", action="store_true", help="also time the compiled forward")
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(args.seed)

    data = random_transitions("HalfCheetah-v5", args.transitions, seed=args.seed).to(device)
    perm = torch.randperm(len(data), generator=torch.Generator().manual_seed(args.seed))
    n_test = len(data) // 5
    test, train = data[perm[:n_test].to(device)], data[perm[n_test:].to(device)]

    obs_dim, act_dim = data["observation"].shape[-1], data["action"].shape[-1]
    ensemble = ProbabilisticEnsemble(obs_dim + act_dim, obs_dim + 1, device=device)
    world_model = WorldModel(
        ensemble, observation_dim=obs_dim, action_dim=act_dim, termination_fn="HalfCheetah-v5"
    )
    trainer = WorldModelTrainer(
        world_model,
        lr=args.lr,
        max_seconds=args.max_seconds,
        generator=torch.Generator(device).manual_seed(0),
    )
    metrics = trainer.fit(train)
    heldout_mse = trainer.elite_mean_mse(test)
    print(
        f"fit: {metrics['epochs']} epochs in {metrics['seconds']:.1f} s, "
        f"held-out elite-mean MSE {heldout_mse:.4f}"
    )

    # Throughput: 100k pairs drawn from the data, TS1 with a random elite each.
    idx = torch.randint(len(data), (args.pairs,), device=device)
    obs, act = data["observation"][idx].float(), data["action"][idx].float()
    slot = world_model.draw_members(obs.shape[:-1])

    @torch.no_grad()
    def ours():
        world_model.predict(obs, act, member_slot=slot)

    # Bare limit: inputs already normalised and laid out [E, N/E, in]; weights pre-gathered.
    num_elites = ensemble.num_elites
    x = world_model.input_normalizer.normalize(torch.cat([obs, act], -1))
    layout = x[: args.pairs - args.pairs % num_elites].reshape(num_elites, -1, x.shape[-1])
    bare = make_bare_forward(ensemble, layout, sample=True)

    ours_s = timed(ours, args.repeats)
    bare_s = timed(bare, args.repeats)
    result = {
        "benchmark": "world_model",
        "env": "HalfCheetah-v5",
        "transitions": args.transitions,
        "heldout_mse": round(heldout_mse, 5),
        "fit_seconds": round(metrics["seconds"], 2),
        "fit_epochs": metrics["epochs"],
        "imagined_per_s": round(args.pairs / ours_s),
        "bare_bmm_per_s": round(layout.shape[0] * layout.shape[1] / bare_s),
        "ratio_to_bare": round(
            (args.pairs / ours_s) / (layout.shape[0] * layout.shape[1] / bare_s), 3
        ),
    }
    if args.compile:
        ensemble.compile_layers()
        t0 = time.perf_counter()
        ours()  # compiles
        result["compile_seconds"] = round(time.perf_counter() - t0, 1)
        result["imagined_compiled_per_s"] = round(args.pairs / timed(ours, args.repeats))
    result |= {
        "device": str(device),
        **provenance(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
