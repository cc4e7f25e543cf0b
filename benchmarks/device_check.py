"""The GPU check, prepared before a GPU arrives: one run, one JSON file.

    DEVICE=cuda benchmarks/device_check.sh            # or: make device-check
    python benchmarks/device_check.py --device cpu --budget ci --out outputs/device_check.json

Each section runs on ``--device`` and records its figures, its seconds and, where it fails or
does not apply, an ``error`` or a ``skipped`` reason, so one broken part does not hide the others:

- ``cuda_tests``: the CUDA-parametrised tests (``-k cuda`` over the files using the ``device``
  fixture, and the termination rules' device test); on a machine without CUDA they skip.
- ``recipes``: ``recipes/demorl.py task=pendulum scale=tiny device=<device>`` for the presets
  ``sac``, ``mbpo`` and ``demorl`` (return code, seconds, final evaluation).
- ``sac_updates``: SAC updates per second (HalfCheetah sizes: 17 -> 6, 256 x 256, batch 256)
  of :class:`~torchrl_demorl.objectives.SACUpdate`, eager, under ``torch.compile``, and
  compiled inside TensorDict's ``CudaGraphModule`` (what LeanRL measures: 725 updates/s on an
  H100); CUDA graphs are skipped on CPU, with the reason.
- ``world_model_fit_step``: one gradient step of the 7-member ensemble (4 x 200, batch 256 per
  member) against the same step written in bare ``torch`` (``baddbmm``, Gaussian NLL, Adam).
- ``planner_round``: ``benchmarks/planner.py`` (one ``plan_rollout`` round on the learned-model
  env, beside the bare batched ensemble forward on as many inputs).
- ``halfcheetah_demorl``: env steps of ``preset=demorl`` on HalfCheetah-v5 at the paper's update
  ratio (``utd_ratio=40``, MBPO's G), timed (1,000 steps with ``--budget full``; the ``ci``
  budget runs 60 steps at ``scale=tiny`` sizes, still 40 updates per step).

``--budget full`` is sized for <= 8 minutes on one H100; ``--budget ci`` for < 2 minutes on a
CPU (``tests/test_device_check.py`` runs it). The JSON also names the machine (``provenance``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from provenance import provenance  # noqa: E402

# the files whose tests take the ``device`` fixture (tests/conftest.py), and the termination
# rules' own device loop; ``-k cuda`` selects their CUDA cases
CUDA_TEST_FILES = [
    "tests/test_devices.py",
    "tests/test_planner.py",
    "tests/test_planner_budget.py",
    "tests/test_planner_design.py",
    "tests/test_planner_tail.py",
    "tests/test_stored_data.py",
    "tests/test_termination.py",
]
PRESETS = ("sac", "mbpo", "demorl")
# per budget: SAC updates timed, world-model steps timed, planner.py arguments,
# HalfCheetah steps (and their extra overrides), subprocess time limits (s)
BUDGETS = {
    "full": dict(
        sac_updates=500,
        hidden=256,  # SAC's 256 x 256 (HalfCheetah); the ensemble's 4 x 200
        batch=256,
        fit_steps=50,
        planner_args=["--start-states", "10000", "--latency-repeats", "20"],
        cheetah_steps=1000,
        cheetah_overrides=["task.init_random_steps=250", "task.epoch_steps=250"],
        recipe_timeout=240,
        cheetah_timeout=300,
        compile=True,
    ),
    "ci": dict(
        sac_updates=5,
        hidden=32,  # CI keeps the code paths working; its figures are not the point
        batch=32,
        fit_steps=3,
        planner_args=[
            "--start-states",
            "10",
            "--candidates",
            "16",
            "--horizon",
            "5",
            "--latency-repeats",
            "2",
            "--threads",
            "1",
        ],
        cheetah_steps=60,
        cheetah_overrides=[
            "scale=tiny",
            "task.init_random_steps=40",
            "task.epoch_steps=60",
            "task.max_episode_steps=60",
            "task.eval_episodes=1",
            "preset.utd_ratio=40",
            "model.max_epochs=1",
        ],
        recipe_timeout=120,
        cheetah_timeout=120,
        compile=False,  # torch.compile's first call alone takes ~1 min on a CPU
    ),
}
ENV = {**os.environ, "WANDB_MODE": "offline", "HYDRA_FULL_ERROR": "1"}


def _section(name: str, results: dict, fn) -> None:
    """Run one section; its figures, seconds and any error go under ``results[name]``."""
    start = time.perf_counter()
    try:
        results[name] = fn()
    except Exception as error:  # a broken part is recorded, the others still run
        results[name] = {"ok": False, "error": f"{type(error).__name__}: {error}"[-2000:]}
    results[name]["seconds"] = round(time.perf_counter() - start, 1)
    print(f"[device_check] {name}: {json.dumps(results[name])[:400]}", flush=True)


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(
            args, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired as error:
        out = (error.stdout or b"").decode() if isinstance(error.stdout, bytes) else error.stdout
        return subprocess.CompletedProcess(args, 124, out or "", f"timed out after {timeout} s")


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _rate(fn, n: int, device: torch.device, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    _sync(device)
    start = time.perf_counter()
    for _ in range(n):
        fn()
    _sync(device)
    return n / (time.perf_counter() - start)


# ---------------------------------------------------------------- sections
def cuda_tests(device: torch.device) -> dict:
    if device.type != "cuda" or not torch.cuda.is_available():  # they would all skip
        return {"ok": True, "skipped": f"no CUDA device ({device}): the CUDA cases would skip",
                "files": CUDA_TEST_FILES}  # fmt: skip
    proc = _run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-k", "cuda",
         *CUDA_TEST_FILES],
        timeout=300,
    )  # fmt: skip
    tail = proc.stdout.strip().splitlines()[-1:] or [proc.stderr[-300:]]
    counts = {k: int(v) for v, k in re.findall(r"(\d+) (passed|failed|skipped|error)", tail[0])}
    result = {"rc": proc.returncode, "summary": tail[0], **counts}
    result["ok"] = proc.returncode == 0 or (proc.returncode == 5 and not counts.get("failed"))
    if not torch.cuda.is_available():
        result["note"] = "no CUDA device: the CUDA cases skip (they run where one is present)"
    if proc.returncode not in (0, 5):
        result["output_tail"] = proc.stdout[-3000:]
    return result


def _recipe(overrides: list[str], run_dir: Path, timeout: float) -> dict:
    args = [sys.executable, "recipes/demorl.py", *overrides, f"run_dir={run_dir}", "overwrite=true"]
    start = time.perf_counter()
    proc = _run(args, timeout)
    result = {"rc": proc.returncode, "ok": proc.returncode == 0,
              "wall_seconds": round(time.perf_counter() - start, 1)}  # fmt: skip
    if match := re.search(r"final eval return (\S+) after (\d+) env steps", proc.stdout):
        result["final_eval_return"], result["env_steps"] = float(match[1]), int(match[2])
    if proc.returncode:
        result["output_tail"] = (proc.stdout[-1500:] + proc.stderr[-3000:]).strip()
    return result


def recipes(device: torch.device, budget: dict, workdir: Path) -> dict:
    result = {}
    for preset in PRESETS:
        overrides = ["task=pendulum", "scale=tiny", f"preset={preset}", f"device={device}"]
        result[preset] = _recipe(
            overrides, workdir / f"pendulum_{preset}", budget["recipe_timeout"]
        )
    result["ok"] = all(r["ok"] for r in result.values())
    return result


def _sac(device: torch.device, budget: dict, *, capturable: bool = False):
    from torchrl.data import Bounded

    from torchrl_demorl.objectives import make_sac_loss, make_sac_modules, make_sac_optimizers

    torch.manual_seed(0)
    obs_dim, act_dim, n, h = 17, 6, budget["batch"], budget["hidden"]
    spec = Bounded(-1.0, 1.0, shape=(act_dim,), device=device)
    actor, qvalue = make_sac_modules(obs_dim, spec, hidden_sizes=(h, h), device=device)
    loss, target_updater = make_sac_loss(actor, qvalue)
    if capturable:  # CUDA graphs replay the optimiser step: its state must stay on the GPU
        opts = {
            k: torch.optim.Adam(
                [{"params": g["params"], "lr": g["lr"]} for g in o.param_groups], capturable=True
            )
            for k, o in make_sac_optimizers(loss).items()
        }
    else:
        opts = make_sac_optimizers(loss)
    from throughput import make_batch  # the SAC benchmark's random batch

    batch = make_batch(n, obs_dim, act_dim).to(device)
    return loss, target_updater, opts, batch


def sac_updates(device: torch.device, budget: dict) -> dict:
    from torchrl_demorl.objectives import SACUpdate

    n = budget["sac_updates"]
    loss, target, opts, batch = _sac(device, budget)
    update = SACUpdate(loss, target, opts)
    result = {"updates_timed": n, "hidden": budget["hidden"], "batch": budget["batch"]}
    result |= {"eager_updates_per_s": round(_rate(lambda: update(batch), n, device), 1)}
    if not budget["compile"]:
        result["compiled_skipped"] = "budget ci: torch.compile's first call takes ~1 min on a CPU"
    else:
        loss, target, opts, batch = _sac(device, budget)
        compiled = SACUpdate(loss, target, opts, compile=True)
        start = time.perf_counter()
        compiled(batch)
        _sync(device)
        result["compile_seconds"] = round(time.perf_counter() - start, 1)
        result["compiled_updates_per_s"] = round(_rate(lambda: compiled(batch), n, device), 1)
    if device.type != "cuda":
        result["cudagraphs_skipped"] = f"CUDA graphs need a CUDA device (running on {device})"
    else:
        try:
            from tensordict.nn import CudaGraphModule

            loss, target, opts, batch = _sac(device, budget, capturable=True)
            step = SACUpdate(loss, target, opts, compile=budget["compile"])._step
            graphed = CudaGraphModule(step, in_keys=[], out_keys=[], warmup=5)
            rate = _rate(lambda: graphed(batch), n, device, warmup=8)  # warm-up, capture
            result["cudagraphs_updates_per_s"] = round(rate, 1)
            result["cudagraphs_with_compile"] = budget["compile"]
        except Exception as error:
            result["cudagraphs_error"] = f"{type(error).__name__}: {error}"[-1000:]
    result["ok"] = "cudagraphs_error" not in result
    return result


def world_model_fit_step(device: torch.device, budget: dict) -> dict:
    import torch.nn.functional as F

    from torchrl_demorl.models import ProbabilisticEnsemble

    torch.manual_seed(0)
    in_dim, out_dim, batch = 17 + 6, 17 + 1, budget["batch"]
    hidden = 200 if budget["hidden"] == 256 else budget["hidden"]  # the default 4 x 200
    ensemble = ProbabilisticEnsemble(in_dim, out_dim, hidden_features=hidden, device=device)
    k = ensemble.num_members
    x = torch.randn(k, batch, in_dim, device=device)
    y = torch.randn(k, batch, out_dim, device=device)
    fused = device.type in ("cpu", "cuda")
    opt = torch.optim.Adam(ensemble.param_groups(1e-3), fused=fused)

    def ours():
        loss, _ = ensemble.loss(x, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    # bare torch: the same MLP, soft log-variance bounds and Gaussian NLL on plain tensors
    weights = [w.detach().clone().requires_grad_() for w in ensemble.weights]
    biases = [b.detach().clone().requires_grad_() for b in ensemble.biases]
    max_lv = torch.full((out_dim,), 0.5, device=device, requires_grad=True)
    min_lv = torch.full((out_dim,), -10.0, device=device, requires_grad=True)
    bare_opt = torch.optim.Adam([*weights, *biases, max_lv, min_lv], lr=1e-3, fused=fused)

    def bare():
        hidden = x
        for i, (w, b) in enumerate(zip(weights, biases)):
            hidden = torch.baddbmm(b, hidden, w)
            hidden = F.silu(hidden) if i < len(weights) - 1 else hidden
        mean, logvar = hidden.chunk(2, -1)
        logvar = max_lv - F.softplus(max_lv - logvar)
        logvar = min_lv + F.softplus(logvar - min_lv)
        nll = ((mean - y) ** 2 * torch.exp(-logvar) + logvar).mean((1, 2)).sum()
        loss = nll + 0.01 * (max_lv.sum() - min_lv.sum())
        bare_opt.zero_grad(set_to_none=True)
        loss.backward()
        bare_opt.step()

    n = budget["fit_steps"]
    ours_rate, bare_rate = _rate(ours, n, device), _rate(bare, n, device)
    return {
        "ok": True,
        "members": k,
        "hidden_features": hidden,
        "batch_per_member": batch,
        "steps_timed": n,
        "fit_step_ms": round(1000 / ours_rate, 3),
        "bare_step_ms": round(1000 / bare_rate, 3),
        "ratio_to_bare": round(ours_rate / bare_rate, 3),
    }


def planner_round(device: torch.device, budget: dict) -> dict:
    args = [
        sys.executable,
        "benchmarks/planner.py",
        "--device",
        str(device),
        *budget["planner_args"],
    ]
    proc = _run(args, timeout=240)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode or not lines:
        return {"ok": False, "rc": proc.returncode, "output_tail": proc.stderr[-3000:]}
    figures = json.loads(lines[-1])
    keep = ("start_states", "candidates", "horizon", "round_seconds", "imagined_per_s",
            "bare_forward_per_s", "ratio_to_bare", "peak_memory_mb", "online_latency_ms",
            "online_latency_previous_shift_ms", "online_latency_5_iterations_ms")  # fmt: skip
    return {"ok": True, **{k: figures[k] for k in keep if k in figures}}


def halfcheetah_demorl(device: torch.device, budget: dict, workdir: Path) -> dict:
    steps = budget["cheetah_steps"]
    overrides = ["task=halfcheetah", "preset=demorl", f"device={device}",
                 *budget["cheetah_overrides"], f"task.total_steps={steps}"]  # fmt: skip
    result = _recipe(overrides, workdir / "halfcheetah_demorl", budget["cheetah_timeout"])
    result |= {"env_steps_asked": steps, "utd_ratio": 40, "overrides": overrides}
    if result["ok"]:
        result["seconds_per_1000_env_steps"] = round(result["wall_seconds"] * 1000 / steps, 1)
    return result


def _write(out: str, results: dict, start: float) -> dict:
    sections = [r for r in results.values() if isinstance(r, dict)]
    results["ok"] = bool(sections) and all(r.get("ok", False) for r in sections)
    results["total_seconds"] = round(time.perf_counter() - start, 1)
    Path(out).write_text(json.dumps(results, indent=1) + "\n")
    return results


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--budget", choices=sorted(BUDGETS), default="full")
    parser.add_argument("--out", default=None, help="JSON path (default: $OUT or outputs/)")
    parser.add_argument(
        "--sections", nargs="*", default=None, help="run only these sections (default: all)"
    )
    args = parser.parse_args(argv)
    out = args.out or (
        str(Path(os.environ["OUT"]) / "device_check.json")
        if os.environ.get("OUT")
        else str(ROOT / "outputs" / "device_check.json")
    )
    device, budget = torch.device(args.device), BUDGETS[args.budget]
    start = time.perf_counter()
    results: dict = {"benchmark": "device_check", "device": str(device), "budget": args.budget}
    if device.type == "cuda":
        results["card"] = torch.cuda.get_device_name(device)
    with tempfile.TemporaryDirectory(prefix="device_check_") as tmp:
        workdir = Path(tmp)
        sections = {
            "cuda_tests": lambda: cuda_tests(device),
            "recipes": lambda: recipes(device, budget, workdir),
            "sac_updates": lambda: sac_updates(device, budget),
            "world_model_fit_step": lambda: world_model_fit_step(device, budget),
            "planner_round": lambda: planner_round(device, budget),
            "halfcheetah_demorl": lambda: halfcheetah_demorl(device, budget, workdir),
        }
        results |= provenance()
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        for name, fn in sections.items():
            if args.sections is None or name in args.sections:
                _section(name, results, fn)
                _write(out, results, start)  # after each section: a hard stop keeps the rest
    results = _write(out, results, start)
    print(f"[device_check] wrote {out} in {results['total_seconds']} s (ok={results['ok']})")
    return results


if __name__ == "__main__":
    sys.exit(0 if main()["ok"] else 1)
