"""In-process A/B of one model step (issue 20): the per-step overhead before and after ``b194f96``.

    git worktree add /tmp/oldwt 235a774   # the commit before the change
    python benchmarks/results/planner_budget/step_overhead/step_ab.py [/tmp/oldwt]

A HalfCheetah-shaped ensemble (7 members, 4 x 200, random weights), one thread. For each batch
size ``m`` and elite layout (every row on one elite, as a planner's candidates of one start
state; or mixed), the median of 40 interleaved rounds of 20 ``EnsembleModelEnv.step_tensors``
calls with ``WorldModel._ts1_forward`` and ``ProbabilisticEnsemble._member_params`` of the old
commit and of this tree, in the same process, and whether the outputs are identical.
"""

from __future__ import annotations

import importlib.util
import statistics
import sys
import time
import types

import torch
from torchrl.envs import DoubleToFloat, GymEnv, TransformedEnv

from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel


def load(path: str, name: str):
    """A module of the old commit, loaded beside this tree's (not on ``sys.path``)."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def main() -> None:
    torch.set_num_threads(1)
    old_root = sys.argv[1] if len(sys.argv) > 1 else "/tmp/oldwt"
    old_wm = load(f"{old_root}/torchrl_demorl/models/world_model.py", "old_world_model")
    old_en = load(f"{old_root}/torchrl_demorl/models/ensemble.py", "old_ensemble")
    ens = ProbabilisticEnsemble(
        23, 18, num_members=7, num_elites=5, hidden_features=200, num_hidden_layers=4
    )
    wm = WorldModel(ens, observation_dim=17, action_dim=6)
    env = TransformedEnv(GymEnv("HalfCheetah-v5"), DoubleToFloat())
    model_env = EnsembleModelEnv.from_env(env, wm)
    impl = {
        "old": (old_wm.WorldModel._ts1_forward, old_en.ProbabilisticEnsemble._member_params),
        "new": (WorldModel._ts1_forward, ProbabilisticEnsemble._member_params),
    }
    for m in (1, 25, 100, 2500):
        x, a = torch.randn(m, 17), torch.zeros(m, 6)
        layouts = {"one elite": torch.zeros(m, dtype=torch.long), "mixed": torch.arange(m) % 5}
        for label, member in layouts.items():
            if m == 1 and label == "mixed":
                continue
            times, outs = {"old": [], "new": []}, {}
            with torch.no_grad():
                for _round in range(40):
                    for name, (ts1, member_params) in impl.items():
                        wm._ts1_forward = types.MethodType(ts1, wm)
                        ens._member_params = types.MethodType(member_params, ens)
                        t0 = time.perf_counter()
                        for _ in range(20):
                            out = model_env.step_tensors(x, a, member=member, scoring="mean")
                        times[name].append((time.perf_counter() - t0) / 20 * 1e3)
                        outs[name] = out
            same = all(torch.equal(p, q) for p, q in zip(outs["old"], outs["new"]))
            old, new = statistics.median(times["old"]), statistics.median(times["new"])
            print(
                f"m={m} {label}: old {old:.3f} ms, new {new:.3f} ms per model step "
                f"(saves {old - new:.3f} ms), identical outputs: {same}",
                flush=True,
            )


if __name__ == "__main__":
    main()
