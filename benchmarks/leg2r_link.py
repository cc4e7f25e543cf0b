"""Issue 32 item 3: the 2R leg learning through the robot link (the paper's hardware training).

    python benchmarks/leg2r_link.py --steps 20000 --root runs/leg2r_link           # the measurement
    python benchmarks/leg2r_link.py --steps 20000 --root runs/leg2r_link --in-process  # + its twin
    python benchmarks/leg2r_link.py --steps 2000 --root /tmp/leg2r_link            # a short check

One run of ``recipes/hil.py task=leg2r_link`` (Leg2R-v1 behind the reference robot server
over loopback UDP: the server's 500 Hz torque loop in real time, the policy at 100 Hz in the
acting process, the learner beside them) for ``--steps`` interactions, into
``<root>/link/<preset>/seed<seed>``. Then its final actor is scored in-process on Leg2R-v1's
10 fixed episodes (``benchmarks/leg2r.py``'s ``score``: the mean foot error in cm over every
step and the return, the figures of the in-process comparison). With ``--in-process`` the same
preset and seed also run in-process (``recipes/demorl.py task=leg2r``, at equal interactions,
into ``<root>/in_process/...``) and are scored the same way.

Prints, last, one JSON line: the control rate the acting side held against the target, the
late and dropped packets (``recipes/hil.py``'s ``link_report``), the training return of every
episode, the score, the wall time and the provenance. A real-time link is sensitive to CPU
load: on a machine shared with other runs, late commands and a rate below 100 Hz are the
load's, not the link's; ``cpu_load`` (the 1-minute load average before and after) says how
busy the machine was.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from provenance import ROOT, provenance

sys.path.insert(0, str(ROOT / "recipes"))


def run_recipe(recipe: str, overrides: list[str]) -> float:
    """Run ``recipes/<recipe>`` with ``overrides`` (the command printed first); its wall time."""
    cmd = [sys.executable, str(ROOT / "recipes" / recipe), *overrides]
    print(shlex.join(cmd), flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    began = time.monotonic()
    subprocess.run(cmd, check=True, cwd=ROOT, env=env)
    return time.monotonic() - began


def finished(summary_path: Path, steps: int) -> bool:
    """Whether ``recipes/hil.py`` finished a run of ``steps`` interactions there."""
    if not summary_path.exists():
        return False
    return json.loads(summary_path.read_text()).get("env_steps", 0) >= steps


def steps_done(run_dir: Path) -> int:
    """The interactions of the run's last checkpoint (0: none)."""
    import torch

    path = run_dir / "checkpoint.pt"
    if not path.exists():
        return 0
    return int(torch.load(path, weights_only=False)["progress"]["env_steps"])


def score_run(run_dir: Path) -> dict:
    """The run's final actor on Leg2R-v1's fixed episodes (``leg2r.score``).

    A link run's config names the link's env (no robot to talk to now): its actor is built
    on Leg2R-v1 in-process, whose specs are the link's (18 observations, 2 torques).
    """
    import leg2r
    import torch
    from omegaconf import OmegaConf
    from run_files import load_checkpoint
    from utils import make_env, make_sac

    from torchrl_demorl.robots import LEG2R_V1_ID

    ckpt = load_checkpoint(run_dir / "checkpoint.pt")
    cfg = OmegaConf.create(ckpt["config"])
    cfg.task.env_id, cfg.task.env_kwargs = LEG2R_V1_ID, {}
    device = torch.device("cpu")
    actor, loss, _, _ = make_sac(cfg, make_env(cfg, seed=0, device=device), device)
    loss.load_state_dict(ckpt["sac"])
    out = leg2r.score(LEG2R_V1_ID, {}, actor, max_steps=cfg.task.max_episode_steps)
    out["env_steps"] = int(ckpt["progress"]["env_steps"])
    out["updates"] = int(ckpt["progress"]["updates"])
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20000, help="interactions (x 1000)")
    parser.add_argument("--preset", default="sac", help="sac or demorl (hil.py's presets)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--root", default="runs/leg2r_link")
    parser.add_argument("--in-process", action="store_true", help="also the in-process twin")
    parser.add_argument("overrides", nargs="*", help="more recipe overrides (both runs)")
    args = parser.parse_args(argv)
    if args.steps < 2000 or args.steps % 1000:
        raise SystemExit(
            f"error: --steps={args.steps}: allowed: a multiple of 1000 (the epoch) of at least "
            "2000 (1000 random steps come first)"
        )
    if args.preset not in ("sac", "demorl"):
        raise SystemExit(f"error: --preset={args.preset!r}: valid choices: sac, demorl")
    root = ROOT / args.root  # relative to the repository (the recipes run there); absolute stays
    common = [f"preset={args.preset}", f"seed={args.seed}", f"task.total_steps={args.steps}",
              "threads=1", "logger.backend=csv", *args.overrides]  # fmt: skip
    load_before = os.getloadavg()[0]
    link_dir = root / "link" / args.preset / f"seed{args.seed}"
    summary_path = link_dir / "hil_summary.json"
    if finished(summary_path, args.steps):  # a rerun would overwrite its link figures
        print(f"reusing the finished link run in {link_dir}", flush=True)
        wall = json.loads(summary_path.read_text()).get("wall_s")
    else:
        overrides = ["task=leg2r_link", f"run_dir={link_dir}", "resume=auto", *common]
        wall = run_recipe("hil.py", overrides)
        summary_path.write_text(
            json.dumps({**json.loads(summary_path.read_text()), "wall_s": wall}, indent=1)
        )
    summary = json.loads(summary_path.read_text())
    result = {
        "mode": "link",
        "preset": args.preset,
        "seed": args.seed,
        "env_steps": summary["env_steps"],
        "updates": summary["updates"],
        "at_acting_end": summary.get("at_acting_end"),
        "wall_s": None if wall is None else round(wall, 1),
        "link": summary["link"],
        "train_returns": summary["train_returns"],
        "score": score_run(link_dir),
    }
    if args.in_process:
        twin = root / "in_process" / args.preset / f"seed{args.seed}"
        wall = None
        if steps_done(twin) < args.steps:
            wall = run_recipe(
                "demorl.py", ["task=leg2r", f"run_dir={twin}", "resume=auto", *common]
            )
        result["in_process"] = {
            "wall_s": None if wall is None else round(wall, 1),
            "score": score_run(twin),
        }
    result["cpu_load"] = {"before": load_before, "after": os.getloadavg()[0],
                          "cores": os.cpu_count()}  # fmt: skip
    (link_dir / "leg2r_link.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({**result, **provenance()}))
    return result


if __name__ == "__main__":
    main()
