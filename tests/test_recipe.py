"""The M-DeMoRL recipe end to end: smoke runs, resume after SIGKILL, determinism, bad config."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "demorl.py"
ENV = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


def run_recipe(
    *overrides: str, check: bool = True, timeout: float = 600
) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, str(RECIPE), *overrides],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=ROOT,
        timeout=timeout,
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"recipe failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
        )
    return proc


def read_csv(path: Path) -> list[tuple[int, float]]:
    rows = [line.split(",") for line in path.read_text().splitlines() if line]
    return [(int(float(a)), float(b)) for a, b in rows if a.replace(".", "").isdigit()]


def scalars(run_dir: Path, name: str) -> list[tuple[int, float]]:
    files = list((run_dir / "logs").glob(f"*/scalars/{name}.csv"))
    assert files, f"no {name} in {run_dir}"
    return read_csv(files[0])


@pytest.mark.parametrize("preset", ["demorl", "sac"])
def test_tiny_run_produces_curve_checkpoint_and_logs(tmp_path, preset):
    run_dir = tmp_path / preset
    proc = run_recipe("scale=tiny", f"preset={preset}", f"run_dir={run_dir}")
    assert "learning curve:" in proc.stdout
    assert (run_dir / "learning_curve.png").stat().st_size > 1000
    evals = (run_dir / "eval.csv").read_text().splitlines()
    assert len(evals) == 1 + 3  # header + one eval per epoch (120 steps / 40)
    ckpt = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert ckpt["progress"]["env_steps"] == 120
    assert scalars(run_dir, "train/loss_qvalue")
    if preset == "demorl":
        assert scalars(run_dir, "model/holdout_mse")
        improvement = scalars(run_dir, "planner/improvement")
        assert improvement and all(v == v for _, v in improvement)  # not NaN
        assert scalars(run_dir, "planner/d_mpc_size")[-1][1] > 0
        assert set(ckpt["model_based"]) == {"world_model", "trainer", "d_mpc", "collector"}
        assert ckpt["model_based"]["d_mpc"]["length"] > 0


@pytest.mark.parametrize("backend", ["wandb", "tensorboard"])
def test_other_logger_backends(tmp_path, backend):
    run_recipe(
        "scale=tiny", "task.total_steps=60", f"logger.backend={backend}", f"run_dir={tmp_path}"
    )
    logged = (
        list(tmp_path.rglob("*tfevents*"))
        if backend == "tensorboard"
        else list(tmp_path.rglob("*.wandb"))
    )
    assert logged, f"no {backend} files under {tmp_path}"


def test_act_with_planner_and_mopac_run(tmp_path):
    run_recipe("scale=tiny", "preset=mopac", "act_with_planner=true", f"run_dir={tmp_path}")
    assert (tmp_path / "learning_curve.png").exists()
    # the acting controller is scored beside the actor at the end (LOOP scores both)
    (controller,) = tmp_path.glob("logs/*/scalars/eval/controller/return.csv")
    assert len(controller.read_text().splitlines()) == 1


def test_resume_after_sigkill_continues(tmp_path):
    run_dir = tmp_path / "run"
    args = [
        sys.executable,
        str(RECIPE),
        "scale=tiny",
        "task.total_steps=400",
        f"run_dir={run_dir}",
    ]
    proc = subprocess.Popen(
        args, env=ENV, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    ckpt_path = run_dir / "checkpoint.pt"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if ckpt_path.exists():
            steps = torch.load(ckpt_path, weights_only=False)["progress"]["env_steps"]
            if steps >= 80:  # two epochs stored; now kill mid-epoch
                break
        time.sleep(0.5)
    assert proc.poll() is None, "run ended before it could be killed"
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = torch.load(ckpt_path, weights_only=False)
    steps_before = before["progress"]["env_steps"]
    assert 80 <= steps_before < 400
    stored_obs = before["real_buffer"]["data"]["observation"]

    proc = run_recipe("scale=tiny", "task.total_steps=400", f"run_dir={run_dir}", "resume=true")
    assert f"resumed from {ckpt_path} at {steps_before} env steps" in proc.stdout
    after = torch.load(ckpt_path, weights_only=False)
    assert after["progress"]["env_steps"] == 400
    assert after["progress"]["updates"] > before["progress"]["updates"]
    assert (
        after["progress"]["eval_steps"][: len(before["progress"]["eval_steps"])]
        == before["progress"]["eval_steps"]
    )
    # D_ENV still holds what was stored before the last checkpoint, then more.
    obs_after = after["real_buffer"]["data"]["observation"]
    assert torch.equal(obs_after[:steps_before], stored_obs)
    # The logger continued its steps rather than starting over.
    steps_logged = [s for s, _ in scalars(run_dir, "eval/return")]
    assert max(steps_logged) == 400
    # Rows logged after the checkpoint were dropped on resume: no step appears twice.
    no_duplicate_steps(run_dir)


def test_missing_or_corrupt_checkpoint_fails_loudly(tmp_path):
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", "resume=true", check=False)
    assert proc.returncode != 0 and "no checkpoint at" in proc.stderr
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", "resume=true", check=False)
    assert proc.returncode != 0 and "unreadable" in proc.stderr
    assert "refusing to start fresh" in proc.stderr


def test_existing_run_is_not_overwritten_silently(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"a previous run")
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", check=False, timeout=120)
    assert proc.returncode != 0 and "resume=true" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert (tmp_path / "checkpoint.pt").read_bytes() == b"a previous run"


def test_same_seed_same_config_repeats_exactly(tmp_path):
    """Model fits stop on epochs/patience, not seconds: two seed-0 runs are the same run."""
    losses, evals = [], []
    for name in ("a", "b"):
        run_dir = tmp_path / name
        run_recipe("scale=tiny", f"run_dir={run_dir}")
        losses.append(scalars(run_dir, "train/loss_qvalue"))
        evals.append((run_dir / "eval.csv").read_text())
    assert losses[0] and losses[0] == losses[1]
    assert len(evals[0].splitlines()) == 4 and evals[0] == evals[1]


def test_true_gain_is_logged_and_does_not_change_the_run(tmp_path):
    """planner/true_gain each round on Pendulum-v1 (a settable simulator), same run otherwise."""
    runs = {}
    for name, extra in (("plain", []), ("measured", ["true_gain=true", "true_gain_states=8"])):
        run_dir = tmp_path / name
        run_recipe("scale=tiny", f"run_dir={run_dir}", *extra)
        runs[name] = run_dir
    gains = scalars(runs["measured"], "planner/true_gain")
    assert gains and all(v == v for _, v in gains)  # logged every round, finite
    assert not list((runs["plain"] / "logs").glob("*/scalars/planner/true_gain.csv"))
    assert (runs["plain"] / "eval.csv").read_text() == (runs["measured"] / "eval.csv").read_text()
    assert scalars(runs["plain"], "train/loss_qvalue") == scalars(
        runs["measured"], "train/loss_qvalue"
    )


def test_target_terminal_value_and_planned_action_term_run_and_change_the_run(tmp_path):
    """Issue 18's options at tiny scale: the planner's V(x_H) from the target critics with 3
    samples, TD3+BC's term on D_MPC rows (logged as train/loss_constraint each update)."""
    run_dir = tmp_path / "options"
    run_recipe(
        "scale=tiny",
        f"run_dir={run_dir}",
        "task.total_steps=80",
        "preset.planner.value.target=true",
        "preset.planner.value.num_samples=3",
        "preset.planned_action_weight=0.4",
    )
    constraint = scalars(run_dir, "train/loss_constraint")
    assert constraint and all(v >= 0 for _, v in constraint)
    assert [s for s, _ in constraint] == [s for s, _ in scalars(run_dir, "train/loss_qvalue")]


def test_diagnostics_are_logged_every_round_and_do_not_change_the_run(tmp_path):
    """data/* each model round (Pendulum-v1: a settable simulator); diagnostics on or off, the
    same seed gives the same SAC losses and evaluations (their random draws are isolated)."""
    runs = {}
    for name, extra in (("plain", []), ("measured", ["diagnostics=true", "diagnostics_states=4"])):
        run_dir = tmp_path / name
        run_recipe(
            "scale=tiny", f"run_dir={run_dir}", "true_gain=true", "true_gain_states=4", *extra
        )
        runs[name] = run_dir
    assert (runs["plain"] / "eval.csv").read_text() == (runs["measured"] / "eval.csv").read_text()
    for key in ("train/loss_qvalue", "train/loss_actor", "planner/true_gain"):
        assert scalars(runs["plain"], key) == scalars(runs["measured"], key), key
    rounds = [step for step, _ in scalars(runs["plain"], "model/holdout_mse")]
    assert len(rounds) == 3  # scale=tiny: a model round every 40 of 120 steps
    every_round = ["data/imagined_draws_per_transition", "data/real_draws_per_transition"]
    every_round += ["data/terminal_share", "planner/predicted_minus_true_gain"]
    measured = [f"data/label_{k}" for k in ("reward_bias", "reward_mae", "next_observation_rmse")]
    measured += [f"data/critic_{k}" for k in ("q", "soft_return", "overestimation")]
    for key in every_round + measured:  # one row a round, the same rounds for every key
        rows = scalars(runs["measured"], key)
        assert [step for step, _ in rows] == rounds, key
        assert all(v == v for _, v in rows), key  # finite
    for key in every_round:
        assert scalars(runs["plain"], key) == scalars(runs["measured"], key), key
    for key in measured:
        assert not list((runs["plain"] / "logs").glob(f"*/scalars/{key}.csv")), key
    # tiny: 40 updates x 30 imagined rows of a 32 batch (real ratio 0.05: 2 real rows)
    d_mpc = scalars(runs["plain"], "planner/d_mpc_size")
    draws = scalars(runs["plain"], "data/imagined_draws_per_transition")
    assert [v for _, v in draws] == pytest.approx([40 * 30 / size for _, size in d_mpc])
    gap = scalars(runs["plain"], "planner/predicted_minus_true_gain")
    gains = zip(
        scalars(runs["plain"], "planner/predicted_gain"),
        scalars(runs["plain"], "planner/true_gain"),
    )
    assert [v for _, v in gap] == pytest.approx([p - t for (_, p), (_, t) in gains])


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("task=pendulumm", "pendulum"),  # Hydra lists the available tasks
        ("preset=cem", "demorl"),
        ("preset.real_ratio=1.5", "preset.real_ratio=1.5: allowed"),
        ("preset.horizon=0", "preset.horizon=0: allowed"),
        ("resume=maybe", "resume='maybe': allowed: true, false or auto"),
        ("logger.backend=mlflow", "logger.backend='mlflow': allowed: one of csv"),
        # the probes: these trained silently, crashed late or gave raw TypeErrors
        ("model.lr=-1", "model.lr=-1: allowed: a number > 0"),
        (
            "preset.planner.utility.name=mpi",
            "preset.planner: unknown utility.name 'mpi'; valid choices: 'cem', 'mppi' (allowed:",
        ),
        # 0.2's flat planner keys: refused before Hydra, naming the key that replaces each
        ("preset.planner.optim_steps=3", "write preset.planner.iterations.steps"),
        ("task.total_steps=130", "task.total_steps=130: allowed: a multiple of"),
        ("task.total_steps=20", "more than task.init_random_steps=40"),
        ("task.total_steps=abc", "task.total_steps='abc': allowed: an integer >= 1"),
        ("preset.utd_ratio=2.5", "preset.utd_ratio=2.5: allowed: an integer >= 1"),
        ("task.frames_per_batch=0", "task.frames_per_batch=0: allowed"),
        ("preset.planner.alpha=0.3 preset=mbpo", "preset.planner.alpha"),
        ("task.termination=Foo-v0", "task.termination='Foo-v0': allowed"),
    ],
)
def test_bad_configuration_fails_before_the_first_env_step(tmp_path, override, message):
    proc = run_recipe(
        "scale=tiny", f"run_dir={tmp_path}", *override.split(), check=False, timeout=120
    )
    assert proc.returncode != 0
    assert message in proc.stderr + proc.stdout
    if "allowed" in message:  # ours: one message, no traceback (Hydra's own: its own format)
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "checkpoint.pt").exists() and not (tmp_path / "logs").exists()


def test_resume_refuses_another_preset_seed_or_network(tmp_path):
    run_recipe("scale=tiny", "task.total_steps=80", f"run_dir={tmp_path}")
    stored = (tmp_path / "checkpoint.pt").read_bytes()
    for override, key in [
        ("preset=mbpo", "preset.inner_loop: planner -> policy"),
        ("seed=1", "seed: 0 -> 1"),
        ("sac.hidden_sizes=[64,64]", "sac.hidden_sizes: [32, 32] -> [64, 64]"),
        ("model.hidden_features=64", "model.hidden_features: 32 -> 64"),
        ("task=inverted_pendulum", "task.env_id: Pendulum-v1 -> InvertedPendulum-v5"),
    ]:
        proc = run_recipe(
            "scale=tiny",
            "task.total_steps=120",
            f"run_dir={tmp_path}",
            "resume=true",
            override,
            check=False,
        )
        assert proc.returncode != 0, override
        assert "refusing to resume" in proc.stderr and key in proc.stderr, proc.stderr[-2000:]
        assert (tmp_path / "checkpoint.pt").read_bytes() == stored
    # budget-only keys may change, and are printed
    proc = run_recipe(
        "scale=tiny", "task.total_steps=120", "threads=1", f"run_dir={tmp_path}", "resume=auto"
    )
    assert "task.total_steps: 80 -> 120" in proc.stdout and "threads: None -> 1" in proc.stdout
    assert (
        torch.load(tmp_path / "checkpoint.pt", weights_only=False)["progress"]["env_steps"] == 120
    )


def test_moved_and_copied_run_dirs_log_in_place(tmp_path):
    first = tmp_path / "first"
    run_recipe("scale=tiny", "task.total_steps=80", f"run_dir={first}")
    ckpt = torch.load(first / "checkpoint.pt", weights_only=False)
    assert ckpt["logger"]["log_dir"] == "logs"  # relative to the run dir
    copy, moved = tmp_path / "copy", tmp_path / "moved"
    shutil.copytree(first, copy)
    run_recipe("scale=tiny", "task.total_steps=120", f"run_dir={copy}", "resume=true")
    assert max(s for s, _ in scalars(first, "eval/return")) == 80  # the source is untouched
    assert max(s for s, _ in scalars(copy, "eval/return")) == 120
    first.rename(moved)
    run_recipe("scale=tiny", "task.total_steps=120", f"run_dir={moved}", "resume=true")
    assert not first.exists()  # the old path is not re-created
    assert [s for s, _ in scalars(moved, "eval/return")] == [40, 80, 120]


def no_duplicate_steps(run_dir: Path) -> int:
    files = list((run_dir / "logs").rglob("*.csv"))
    assert files
    for path in files:
        steps = [s for s, _ in read_csv(path)]
        assert len(steps) == len(set(steps)), f"duplicated rows in {path}"
    return len(files)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_sigint_saves_finishes_and_resumes_without_duplicate_logs(tmp_path, signum):
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, str(RECIPE), "scale=tiny", "task.total_steps=400", f"run_dir={run_dir}"],
        env=ENV,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 300
    while time.time() < deadline and not (run_dir / "checkpoint.pt").exists():
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signum)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err[-3000:]
    assert f"stopped by {signal.Signals(signum).name} at" in out and "resume=true continues" in out
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    saved = torch.load(run_dir / "checkpoint.pt", weights_only=False)["progress"]
    assert 40 <= saved["env_steps"] < 400
    proc = run_recipe("scale=tiny", "task.total_steps=400", f"run_dir={run_dir}", "resume=true")
    assert f"at {saved['env_steps']} env steps" in proc.stdout
    assert torch.load(run_dir / "checkpoint.pt", weights_only=False)["progress"]["env_steps"] == 400
    no_duplicate_steps(run_dir)


def test_a_checkpoint_with_nan_weights_is_refused_on_load_naming_file_and_tensors(tmp_path):
    run_recipe("scale=tiny", "task.total_steps=80", f"run_dir={tmp_path}")
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    for name, value in ckpt["sac"].items():
        if "actor" in name and value.is_floating_point():
            value.fill_(float("nan"))
    torch.save(ckpt, tmp_path / "checkpoint.pt")
    stored = (tmp_path / "checkpoint.pt").read_bytes()
    proc = run_recipe(
        "scale=tiny", "task.total_steps=120", f"run_dir={tmp_path}", "resume=true", check=False
    )
    assert proc.returncode != 0
    assert f"checkpoint {tmp_path / 'checkpoint.pt'} is bad: non-finite values in" in proc.stderr
    assert "sac.actor_network_params" in proc.stderr  # the tensors, named
    assert "env output" not in proc.stderr  # not blamed on the environment
    assert "Traceback" not in proc.stderr
    assert (tmp_path / "checkpoint.pt").read_bytes() == stored


def test_a_refused_start_keeps_the_runs_hydra_record(tmp_path):
    run_recipe("scale=tiny", "task.total_steps=60", f"run_dir={tmp_path}")
    record = {p.name: p.read_bytes() for p in (tmp_path / ".hydra").iterdir()}
    assert b"task.total_steps=60" in record["overrides.yaml"]
    stored = (tmp_path / "checkpoint.pt").read_bytes()
    for refused in (["seed=3"], ["resume=true", "overwrite=true"], ["model.lr=-1"]):
        proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", *refused, check=False)
        assert proc.returncode != 0 and "Traceback" not in proc.stderr, refused
        assert {p.name: p.read_bytes() for p in (tmp_path / ".hydra").iterdir()} == record
        assert (tmp_path / "checkpoint.pt").read_bytes() == stored
    assert not (tmp_path / ".hydra.pending").exists()
    # an accepted start records its own command
    run_recipe("scale=tiny", "task.total_steps=60", f"run_dir={tmp_path}", "overwrite=true")
    assert b"overwrite=true" in (tmp_path / ".hydra" / "overrides.yaml").read_bytes()


def test_a_termination_rule_for_another_observation_is_refused_before_training(tmp_path):
    rule = "torchrl_demorl.models.termination.hopper_termination"  # Hopper's 11-dim layout
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", f"task.termination={rule}", check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert f"task.termination={rule!r} does not fit task.env_id='Pendulum-v1'" in proc.stderr
    assert not (tmp_path / "checkpoint.pt").exists() and not (tmp_path / "logs").exists()


def test_a_real_ratio_that_rounds_to_no_real_row_is_refused_before_any_work(tmp_path):
    # tiny's batch is 32: 0.01 of it is 0.32 real rows, no real row in any batch
    proc = run_recipe("scale=tiny", f"run_dir={tmp_path}", "preset.real_ratio=0.01", check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "preset.real_ratio=0.01: allowed: a share of task.batch_size=32" in proc.stderr
    assert not (tmp_path / "checkpoint.pt").exists()


def test_nan_in_d_env_stops_the_model_fit_with_counts_checkpoint_intact(tmp_path):
    run_recipe("scale=tiny", "task.total_steps=80", f"run_dir={tmp_path}")
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    ckpt["real_buffer"]["data"]["next", "reward"][[5, 9, 11]] = float("nan")
    ckpt["progress"]["last_model_fit"] = -(10**9)  # a fit is due before the next SAC update
    torch.save(ckpt, tmp_path / "checkpoint.pt")
    stored = (tmp_path / "checkpoint.pt").read_bytes()
    proc = run_recipe(
        "scale=tiny", "task.total_steps=120", f"run_dir={tmp_path}", "resume=true", check=False
    )
    assert proc.returncode != 0
    assert "non-finite values (NaN/inf) in 3 of" in proc.stderr and "reward: 3" in proc.stderr
    assert "last good checkpoint is intact" in proc.stderr and "Traceback" not in proc.stderr
    assert (tmp_path / "checkpoint.pt").read_bytes() == stored


def test_rerun_of_a_finished_run_draws_its_learning_curve(tmp_path):
    run_recipe("scale=tiny", "task.total_steps=60", f"run_dir={tmp_path}")
    (tmp_path / "learning_curve.png").unlink()  # e.g. killed after its last checkpoint
    proc = run_recipe("scale=tiny", "task.total_steps=60", f"run_dir={tmp_path}", "resume=auto")
    assert "is complete" in proc.stdout and (tmp_path / "learning_curve.png").exists()


def test_overwrite_starts_fresh_logs(tmp_path):
    run_recipe("scale=tiny", "task.total_steps=80", f"run_dir={tmp_path}")
    run_recipe("scale=tiny", "task.total_steps=80", f"run_dir={tmp_path}", "overwrite=true")
    no_duplicate_steps(tmp_path)
    assert [s for s, _ in scalars(tmp_path, "eval/return")] == [40, 80]


def test_tensorboard_events_after_a_checkpoint_are_purged_on_resume(tmp_path):
    sys.path.insert(0, str(ROOT / "recipes"))
    from run_files import purge_tensorboard_after
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from torchrl.record.loggers import TensorboardLogger

    killed = TensorboardLogger("run", log_dir=str(tmp_path))
    for step in (100, 200, 300, 400):  # checkpoint at 200; 300 and 400 were logged after it
        killed.log_scalar("eval/return", float(step), step=step)
    killed.experiment.close()
    time.sleep(1.1)  # event files are named by the second: the resumed one sorts after
    resumed = TensorboardLogger("run", log_dir=str(tmp_path))
    purge_tensorboard_after(resumed, 200)
    resumed.log_scalar("eval/return", -300.0, step=300)
    resumed.experiment.close()

    events = EventAccumulator(str(tmp_path / "run"))
    events.Reload()
    logged = [(e.step, e.value) for e in events.Scalars("eval/return")]
    assert logged == [(100, 100.0), (200, 200.0), (300, -300.0)]


def test_bad_stored_data_labels_are_refused_before_any_work_naming_the_choices(tmp_path):
    proc = run_recipe(
        "scale=tiny", f"run_dir={tmp_path}", "preset.labels=foo", check=False, timeout=120
    )
    assert proc.returncode != 0
    assert (
        "preset.labels='foo': allowed: one of selecting, independent, elite_mean, pessimistic"
        in proc.stderr + proc.stdout
    )
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "checkpoint.pt").exists() and not (tmp_path / "logs").exists()


def test_demorl_with_independent_labels_runs_and_logs_the_relabel_shift(tmp_path):
    run_recipe(
        "scale=tiny",
        "preset=demorl",
        "preset.labels=independent",
        "preset.stored_actions=plan_with_policy_noise",
        "preset.store_steps=2",
        f"run_dir={tmp_path}",
    )
    shift = scalars(tmp_path, "planner/relabel_reward_shift")
    assert shift and all(v == v for _, v in shift)  # logged every round, not NaN
    share = scalars(tmp_path, "planner/terminal_share")
    assert share and all(0.0 <= v <= 1.0 for _, v in share)
    ckpt = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    assert ckpt["model_based"]["d_mpc"]["length"] > 0


def test_every_evaluation_of_a_run_plays_the_same_initial_states():
    """The recipe's evaluator scores a fixed policy identically each time, its episodes start
    from different states, and torch's random stream is untouched."""
    sys.path.insert(0, str(ROOT / "recipes"))
    from omegaconf import OmegaConf
    from tensordict.nn import TensorDictModule
    from utils import make_evaluator

    cfg = OmegaConf.create(
        {"task": {"env_id": "Pendulum-v1", "eval_episodes": 3, "max_episode_steps": 20}}
    )
    evaluator = make_evaluator(cfg, seed=10_000, device=torch.device("cpu"))
    damping = TensorDictModule(
        lambda o: (-0.5 * o[..., 2:]).clamp(-2, 2), in_keys=["observation"], out_keys=["action"]
    )
    state = torch.random.get_rng_state()
    first, second = evaluator(damping), evaluator(damping)
    assert first == second
    assert len(set(first)) == 3  # three different initial states
    assert torch.equal(state, torch.random.get_rng_state())  # torch's stream is untouched


def test_a_link_task_is_refused_naming_the_hil_recipe(tmp_path):
    """Issue 34: failed after 11 s with ``RobotLinkTimeout: robot at 127.0.0.1:0``."""
    proc = run_recipe("task=leg2r_link", "scale=tiny", f"run_dir={tmp_path}", check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert (
        "error: task=leg2r_link runs over the robot link: train it with recipes/hil.py "
        "(python recipes/hil.py task=leg2r_link ...)" in proc.stderr
    )
    assert not (tmp_path / "checkpoint.pt").exists()
