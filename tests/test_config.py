"""The recipe's config schema and presets: bad values refused with key, value and what is allowed.

In-process (Hydra's compose API + ``recipes/schema.py``), so the many probes stay fast; the
end-to-end refusals (before the first env step) are in ``test_recipe.py``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

import run_files  # noqa: E402
import utils  # noqa: E402, F401  (registers the robot tasks' termination rules, as the recipe does)
from schema import (  # noqa: E402
    BUDGET_KEYS,
    ConfigError,
    check_config,
    config_differences,
    plain,
)

CONFIG_DIR = str(ROOT / "recipes" / "config")
MBPO_TASKS = ("halfcheetah", "hopper", "walker2d", "ant", "humanoid", "inverted_pendulum")


def composed(*overrides: str):
    with initialize_config_dir(CONFIG_DIR, version_base=None):
        return compose("config", overrides=list(overrides))


def refusal(*overrides: str) -> str:
    cfg = composed(*overrides)
    with pytest.raises(ConfigError) as info:
        check_config(cfg, overrides=list(overrides))
    return str(info.value)


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        # the issue's probes: each one trained silently, failed late or gave a raw TypeError
        ("model.lr=-1", "model.lr=-1: allowed: a number > 0"),
        (
            "preset.planner.utility.name=cme",
            "preset.planner: unknown utility.name 'cme'; valid choices: 'cem', 'mppi'",
        ),
        ("task.eval_episodes=0", "task.eval_episodes=0: allowed: an integer >= 1"),
        ("preset.retain_epochs=0", "preset.retain_epochs=0: allowed: an integer >= 1"),
        ("task.total_steps=abc", "task.total_steps='abc': allowed: an integer >= 1"),
        ("preset.planner.alpha=high", "preset.planner: alpha must lie in [0.0, 1.0]; got 'high'"),
        ("task.batch_size=1.5", "task.batch_size=1.5: allowed: an integer >= 1"),
        ("preset.utd_ratio=2.5", "preset.utd_ratio=2.5: allowed: an integer >= 1"),
        ("task.max_episode_steps=0", "task.max_episode_steps=0: allowed: an integer >= 1"),
        ("task.frames_per_batch=0", "task.frames_per_batch=0: allowed: an integer >= 1"),
        ("preset.real_ratio=1.5", "preset.real_ratio=1.5: allowed: a number in [0.0, 1.0]"),
        ("preset.horizon=0", "preset.horizon=0: allowed: an integer >= 1"),
        ("preset.horizon=[5,1,2,3]", "preset.horizon=[5, 1, 2, 3]: allowed"),
        ("resume=maybe", "resume='maybe': allowed: true, false or auto"),
        ("logger.backend=mlflow", "logger.backend='mlflow': allowed: one of csv"),
        ("seed=-1", "seed=-1: allowed: an integer in [0, 4294967295]"),
        ("model.num_elites=9", "model.num_elites=9: allowed: at most model.num_members=7"),
        ("device=gpu0", "device='gpu0': allowed: a torch device string"),
        ("sac.gamma=0", "sac.gamma=0: allowed: a number in (0.0, 1.0]"),
        ("+task.totl_steps=5", "task.totl_steps: unknown key"),
    ],
)
def test_bad_value_names_key_value_and_what_is_allowed(override, expected):
    assert expected in refusal(override)


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        # found by trying every key with a wrong type, range and unknown value
        (("resume=0",), "resume=0: allowed: true, false or auto"),  # was read as false
        (("preset.horizon=1e9",), "preset.horizon=1000000000.0: allowed: an integer >= 1"),
        (("task.env_id=Pendulum-v9",), "task.env_id='Pendulum-v9': allowed: a registered gym"),
        (("scale=tiny", "preset.horizon=40"), "allowed: at most task.max_episode_steps=30"),
        # the robot link's block and env kwargs were not checked at all
        (
            ("task=leg2r_link", "task.link.model_time_share=1.5"),
            "task.link.model_time_share=1.5: allowed: a number in (0.0, 1.0)",
        ),
        (
            ("task=leg2r_link", "task.link.updates_per_round=abc"),
            "task.link.updates_per_round='abc': allowed: an integer >= 1",
        ),
        (("task=leg2r_link", "+task.link.spawn=false"), "task.link.spawn: unknown key"),
        (
            ("task=leg2r_link", "task.env_kwargs.port=abc"),
            "task.env_kwargs.port='abc': allowed: an integer in [0, 65535]",
        ),
        (("task=leg2r_link", "+task.env_kwargs.hots=x"), "task.env_kwargs.hots: unknown key"),
    ],
)
def test_values_found_by_probing_every_key_are_refused(overrides, expected):
    assert expected in refusal(*overrides)


def test_the_schema_holds_no_default_values_the_yaml_is_their_one_source():
    node = plain(composed())
    del node["model"]["lr"], node["sac"]["gamma"]
    with pytest.raises(ConfigError) as info:
        check_config(node)
    assert "model.lr: missing; allowed: a number > 0" in str(info.value)
    assert "sac.gamma: missing; allowed: a number in (0.0, 1.0]" in str(info.value)


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        # total_steps below init_random_steps: nothing would ever learn
        (
            ("task.total_steps=100", "task.init_random_steps=200"),
            "more than task.init_random_steps",
        ),
        # 130 with batches of 20 ran 140
        (("scale=tiny", "task.total_steps=130"), "task.total_steps=130: allowed: a multiple of"),
        (("scale=tiny", "task.epoch_steps=50"), "task.epoch_steps=50: allowed: a multiple of"),
        (("preset=sac", "act_with_planner=true"), "act_with_planner=true: allowed only with"),
        (("preset=sac", "preset.real_ratio=0.5"), "allowed: 1.0 with preset.inner_loop=none"),
        # a planner value given to a preset whose inner loop never reads it
        (
            ("preset=mbpo", "+preset.planner.alpha=0.3"),
            "has no effect with preset.inner_loop=policy",
        ),
        (("preset=sac", "preset.horizon=5"), "has no effect with preset.inner_loop=none"),
        (("preset=sac", "model.lr=0.1"), "has no effect with preset.inner_loop=none"),
        # another object's knob is no setting of this one (it was "has no effect" in 0.2)
        (
            ("preset=demorl", "+preset.planner.utility.temperature=5"),
            "preset.planner: unknown planner setting utility.temperature for CEMEliteUtility",
        ),
        (
            ("preset=mopac", "preset.planner.utility.elite_fraction=0.2"),
            "unknown planner setting utility.elite_fraction for MPPIUtility; valid settings of "
            "utility: temperature",
        ),
        (
            ("preset=demorl", "preset.planner.shift={name: feedback, sample: true}"),
            "preset.planner: unknown planner settings shift.policy_candidates, shift.sample for "
            "FeedbackShift; valid settings of shift: none",
        ),
        # asking MBPO to plan needs a planner block
        (("preset=mbpo", "preset.inner_loop=planner"), "preset.planner: missing planner settings"),
    ],
)
def test_relations_between_keys_are_checked(overrides, expected):
    assert expected in refusal(*overrides)


def test_all_problems_in_one_message():
    message = refusal("model.lr=-1", "task.eval_episodes=0", "task.total_steps=abc")
    assert message.count("allowed") == 3


def test_plain_override_of_an_unread_planner_value_is_refused_by_hydra():
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match="preset.planner.alpha"):
        composed("preset=mbpo", "preset.planner.alpha=0.3")


def test_mbpo_can_be_asked_to_plan_and_then_reads_the_planner():
    def hydra(value) -> str:  # a value in Hydra's override grammar
        if isinstance(value, dict):
            return "{" + ",".join(f"{k}:{hydra(v)}" for k, v in value.items()) + "}"
        if value is None or isinstance(value, bool):
            return {None: "null", True: "true", False: "false"}[value]
        return str(value)

    block = hydra(plain(composed("preset=demorl").preset.planner))[1:-1]
    cfg = composed("preset=mbpo", "preset.inner_loop=planner", f"+preset.planner={{{block}}}")
    check_config(cfg, overrides=[])
    assert cfg.preset.inner_loop == "planner" and cfg.preset.planner.utility.name == "cem"


@pytest.mark.parametrize("task", ["pendulum", *MBPO_TASKS, "leg2r", "quadruped", "leg2r_link"])
@pytest.mark.parametrize("preset", ["demorl", "mopac", "mbpo", "sac"])
@pytest.mark.parametrize("scale", ["full", "cpu", "tiny"])
def test_every_shipped_combination_passes_the_schema(task, preset, scale):
    check_config(composed(f"task={task}", f"preset={preset}", f"scale={scale}"), overrides=[])


@pytest.mark.parametrize(
    ("task", "horizon", "utd", "train_every", "retain"),
    [  # jannerm/mbpo examples/config/<task>/0.py
        ("halfcheetah", [20, 150, 1, 1], 40, 250, 1),
        ("hopper", [20, 150, 1, 15], 20, 250, 1),
        ("walker2d", [20, 150, 1, 1], 20, 250, 1),
        ("ant", [20, 100, 1, 25], 20, 250, 1),
        ("humanoid", [20, 300, 1, 25], 20, 1000, 5),
        ("inverted_pendulum", [1, 15, 1, 1], 10, 250, 1),
    ],
)
def test_mbpo_preset_has_mbpo_published_settings(task, horizon, utd, train_every, retain):
    p = plain(composed(f"task={task}", "preset=mbpo").preset)
    assert p["inner_loop"] == "policy" and p["planner"] is None
    assert p["horizon"] == horizon and p["utd_ratio"] == utd
    assert p["model_train_every"] == train_every and p["retain_epochs"] == retain
    assert p["start_states"] == 100_000 and p["real_ratio"] == 0.05


@pytest.mark.parametrize("task", MBPO_TASKS)
def test_demorl_differs_from_mbpo_only_in_the_inner_loop(task):
    shaping, _ = config_differences(
        plain(composed(f"task={task}", "preset=mbpo")),
        plain(composed(f"task={task}", "preset=demorl")),
    )
    keys = {line.split(":")[0] for line in shaping}
    allowed = ("preset.name", "preset.inner_loop", "preset.planner", "preset.horizon")
    allowed += ("preset.start_states", "run_dir")
    assert keys and all(k.startswith(allowed) for k in keys), keys


@pytest.mark.parametrize("task", ["halfcheetah", "hopper", "walker2d"])
def test_mopac_preset_has_mopac_published_settings(task):
    p = plain(composed(f"task={task}", "preset=mopac").preset)
    assert p["planner"]["utility"]["name"] == "mppi" and p["planner"]["num_candidates"] == 50
    assert p["planner"]["proposal"]["action_std"] == 0.5 and p["planner"]["alpha"] == 1.0
    assert p["horizon"] == [0, 80, 5, 15] and p["start_states"] == 10_000
    assert p["real_ratio"] == 0.8 and p["retain_epochs"] == 1


def test_every_task_yaml_states_its_termination_rule():
    for path in (ROOT / "recipes" / "config" / "task").glob("*.yaml"):
        assert "termination" in OmegaConf.load(path), path.name


def test_unknown_termination_id_says_how_to_set_it():
    message = refusal("task.termination=Pendulum-v9")
    assert "Pendulum-v1" in message  # the known ids
    assert "none" in message and "module.function" in message
    assert "task.termination=" in message and "recipes/config/task" in message


def test_termination_follows_the_env_id_unless_set():
    cfg = composed("task=pendulum", "task.env_id=InvertedPendulum-v5")
    assert cfg.task.termination == "InvertedPendulum-v5"  # not Pendulum's stale rule
    check_config(cfg, overrides=[])


def test_another_envs_termination_rule_is_refused_naming_both():
    message = refusal("task=hopper", "task.termination=Walker2d-v5")
    assert "task.termination='Walker2d-v5'" in message and "task.env_id='Hopper-v5'" in message
    assert "allowed: Hopper-v5" in message and "none" in message


def test_store_steps_beyond_the_runs_largest_horizon_is_refused():
    # task=pendulum preset=demorl: horizon [1, 5, 3, 10] reaches 10 by epoch 5 of 10
    message = refusal("preset=demorl", "preset.store_steps=11")
    assert "preset.store_steps=11: allowed: at most the run's largest horizon, 10" in message
    # a short run stops before the schedule's end: its largest horizon is smaller
    message = refusal("preset=demorl", "task.total_steps=400", "preset.store_steps=6")
    assert "largest horizon, 5" in message  # epoch 2: 3 + 7 / 4, rounded
    check_config(composed("preset=demorl", "preset.store_steps=10"), overrides=[])


@pytest.mark.parametrize("resume", ["true", "auto"])
def test_resume_with_overwrite_is_refused_as_contradictory(resume):
    message = refusal(f"resume={resume}", "overwrite=true")
    assert f"overwrite=true with resume={resume}: contradictory" in message
    assert "overwrite=true with resume=false" in message


def test_a_device_this_machine_lacks_is_refused_naming_the_available_ones():
    import torch

    missing = [
        spec
        for spec, present in (
            ("mps", torch.backends.mps.is_available()),
            ("cuda", torch.cuda.is_available()),
            ("cuda:7", torch.cuda.device_count() > 7),
            ("xpu", torch.xpu.is_available()),
        )
        if not present
    ]
    assert missing, "every probed device is present"
    for spec in missing:
        message = refusal(f"device={spec}")
        assert f"device={spec!r}: allowed: a torch device string that this machine has: cpu" in (
            message
        )
    check_config(composed("device=cpu"), overrides=[])


def test_termination_as_dotted_path_or_none():
    for spec in ("none", "torchrl_demorl.models.termination.hopper_termination"):
        check_config(composed(f"task.termination={spec}"), overrides=[])
    assert "cannot import" in refusal("task.termination=torchrl_demorl.nope.fn")


def test_budget_keys_are_the_only_ones_a_resume_may_change():
    stored = plain(composed("scale=tiny"))
    shaping, budget = config_differences(
        stored, plain(composed("scale=tiny", "task.total_steps=400", "threads=1"))
    )
    assert shaping == [] and len(budget) == 2
    for override in ("seed=1", "preset=mbpo", "sac.hidden_sizes=[64,64]", "model.lr=0.01"):
        shaping, _ = config_differences(stored, plain(composed("scale=tiny", override)))
        assert shaping, override
    assert "task.total_steps" in BUDGET_KEYS and "seed" not in BUDGET_KEYS


def test_a_failed_checkpoint_write_is_one_clear_error_and_keeps_the_previous(tmp_path, monkeypatch):
    import torch

    path = tmp_path / "checkpoint.pt"
    run_files.save_checkpoint(path, {"step": 1})

    def full_disk(*args, **kwargs):
        raise RuntimeError("basic_ios::clear: iostream error")

    monkeypatch.setattr(torch, "save", full_disk)
    with pytest.raises(SystemExit, match="is the disk full or read-only"):
        run_files.save_checkpoint(path, {"step": 2})
    monkeypatch.undo()
    assert torch.load(path)["step"] == 1 and not path.with_suffix(".tmp").exists()


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        # issue 18's keys: each refused before any work, naming what is allowed
        ("diagnostics=yes", "diagnostics='yes': allowed: true or false"),
        ("diagnostics_states=0", "diagnostics_states=0: allowed: an integer >= 1"),
        (
            "preset.planner.value.target=polyak",
            "preset.planner: planner setting value: target must be True or False; got 'polyak'",
        ),
        (
            "preset.planner.value.num_samples=0",
            "preset.planner: planner setting value: num_samples must be an integer >= 1; got 0",
        ),
        (
            "preset.planner.value.num_samples=2.5",
            "preset.planner: planner setting value: num_samples must be an integer >= 1; got 2.5",
        ),
        (
            "preset.planned_action_weight=-0.1",
            "preset.planned_action_weight=-0.1: allowed: a finite number >= 0.0",
        ),
        (
            "preset.planned_action_weight=abc",
            "preset.planned_action_weight='abc': allowed: a finite number >= 0.0",
        ),
    ],
)
def test_issue18_keys_are_checked(override, expected):
    assert expected in refusal(override)


def test_issue18_defaults_keep_todays_run_and_measurement_keys_are_budget_keys():
    cfg = composed("preset=demorl")
    assert cfg.diagnostics is False and cfg.diagnostics_states == 32
    assert cfg.preset.planner.value.target is False
    assert cfg.preset.planner.value.num_samples == 1
    for preset in ("demorl", "mopac", "mbpo", "sac"):
        assert composed(f"preset={preset}").preset.planned_action_weight == 0.0
    assert {"diagnostics", "diagnostics_states"} <= set(BUDGET_KEYS)  # measurement only
    # SAC alone has no D_MPC rows for the term to read: an override is refused, not ignored
    assert "preset.planned_action_weight=0.5: has no effect" in refusal(
        "preset=sac", "preset.planned_action_weight=0.5"
    )
    check_config(
        composed(
            "preset=demorl",
            "preset.planner.value.target=true",
            "preset.planner.value.num_samples=4",
            "preset.planned_action_weight=0.4",
            "diagnostics=true",
        ),
        overrides=[],
    )


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (
            ("preset.labels=foo",),
            "preset.labels='foo': allowed: one of selecting, independent, elite_mean, pessimistic",
        ),
        (
            ("preset.stored_actions=noisy",),
            "preset.stored_actions='noisy': allowed: one of plan, plan_with_policy_noise, "
            "policy_at_planned_states, plan_and_policy, policy_twice",
        ),
        (
            ("preset.label_penalty=-1.0",),
            "preset.label_penalty=-1.0: allowed: a finite number >= 0.0",
        ),
        (("preset.store_steps=0",), "preset.store_steps=0: allowed: null or an integer >= 1"),
        (
            ("preset=mbpo", "preset.stored_actions=plan_with_policy_noise"),
            "preset.stored_actions=plan_with_policy_noise: allowed: plan with "
            "preset.inner_loop=policy",
        ),
        (
            ("preset=demorl", "preset.label_penalty=2.0"),
            "has no effect with preset.labels=selecting; allowed: set preset.labels=pessimistic",
        ),
        (("preset=sac", "preset.labels=independent"), "has no effect with preset.inner_loop=none"),
    ],
)
def test_stored_data_keys_are_refused_naming_the_valid_choices(overrides, expected):
    message = refusal(*overrides)
    assert expected in message
    assert message.count("allowed") == 1  # one error per bad value


@pytest.mark.parametrize(
    "overrides",
    [
        ("preset=demorl", "preset.labels=pessimistic", "preset.label_penalty=0.5"),
        ("preset=mopac", "preset.stored_actions=plan_with_policy_noise", "preset.store_steps=1"),
        ("preset=mbpo", "preset.labels=elite_mean", "preset.store_steps=1"),
        ("preset=sac",),
    ],
)
def test_stored_data_keys_accept_their_choices(overrides):
    cfg = composed(*overrides)
    check_config(cfg, overrides=list(overrides))
    assert cfg.preset.labels in ("selecting", "independent", "elite_mean", "pessimistic")


def test_a_stop_during_the_model_fit_ends_the_round_and_leaves_it_owed():
    """SIGTERM during a model round: the fit ends after its epoch, the inner loop is skipped."""
    import torch
    from learner import Learner

    from torchrl_demorl.data import random_transitions

    cfg = composed("scale=tiny")
    env = utils.make_env(cfg, seed=0, device=torch.device("cpu"))
    learner = Learner(cfg, env, torch.device("cpu"))
    learner.add_real(random_transitions(env, 200))

    class Requested:  # StopOnSignal's interface: a flag set by the signal handler
        requested = True

    assert learner.model_due()
    assert learner.model_round(0, stop=Requested()) == {}
    assert learner.model_based.last_fit["stopped_by"] == "stop"
    assert learner.model_based.last_fit["epochs"] == 1
    assert len(learner.model_based.d_mpc) == 0  # no inner loop on a half-fitted model
    assert learner.model_due()  # still owed: a resumed run fits again
    assert learner.model_round(0)["model/epochs"] >= 1 and len(learner.model_based.d_mpc) > 0


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        # issue 21 item 3, second round: each was accepted and meaningless
        (
            ("preset=demorl", "preset.labels=pessimistic", "preset.label_penalty=inf"),
            "preset.label_penalty=inf: allowed: a finite number >= 0.0",  # -inf / NaN labels
        ),
        (
            ("preset=demorl", "preset.planned_action_weight=inf"),
            "preset.planned_action_weight=inf: allowed: a finite number >= 0.0",  # inf loss
        ),
        (
            ("preset=demorl", "preset.planner.iterations.early_stop={tolerance: inf}"),
            "preset.planner: planner setting iterations.early_stop: early stop tolerance must lie "
            "in [0.0, inf); got inf",
        ),
        # (a terminal value's settings without one cannot be given: value: null has no keys)
        (
            ("preset=mopac", "preset.planner.iterations.early_stop={tolerance: 0.01}"),
            "preset.planner.iterations.early_stop={tolerance: 0.01}: has no effect with "
            "preset.planner.iterations.steps=1 (one iteration per round); allowed: set "
            "preset.planner.iterations.steps >= 2",
        ),
        (
            (
                "preset=demorl",
                "preset.planner.iterations.steps=1",
                "preset.planner.iterations.population={rate: 2.0}",
            ),
            "preset.planner.iterations.population={rate: 2.0}: has no effect with "
            "preset.planner.iterations.steps=1",
        ),
    ],
)
def test_meaningless_values_and_unread_overrides_of_the_recent_keys_are_refused(
    overrides, expected
):
    message = refusal(*overrides)
    assert expected in message
    assert message.count("allowed") == 1  # one error per bad value


@pytest.mark.parametrize(
    "overrides",
    [
        (
            "preset=demorl",
            "preset.planner.iterations.early_stop={tolerance: 0.01}",
            "preset.planner.iterations.population={rate: 1.25}",
        ),
        ("preset=demorl", "preset.planner.value.num_samples=4"),
        (
            "preset=mopac",
            "preset.planner.iterations.steps=3",
            "preset.planner.iterations.early_stop={tolerance: 0.01}",
        ),
        ("scale=demo",),
        ("scale=demo", "preset=mbpo"),
    ],
)
def test_the_recent_keys_still_accept_their_valid_values(overrides):
    check_config(composed(*overrides), overrides=list(overrides))


# -- issue 34: bad inputs that were silent, obscure or lost data ------------------------------
ISSUE34_REFUSALS = [
    # the circular transition log kept the last 50 of 120 steps; a resume read back 50
    (
        ("task=leg2r_link", "scale=tiny", "task.link.log_capacity=50"),
        "task.link.log_capacity=50: allowed: at least task.total_steps=120 (the circular log "
        "would overwrite real transitions before the learner reads them",
    ),
    # beyond the list: sent to port 0 (no spawned server picks one): the robot never answers
    (
        ("task=leg2r_link", "task.link.spawn_server=false"),
        "task.env_kwargs.port=0 with task.link.spawn_server=false (0 is the port a spawned "
        "server picks; nothing would answer): allowed: the robot's UDP port in [1, 65535]",
    ),
    # NumPy refused the seed in np.random.seed, a raw traceback
    (("seed=4294967296",), "seed=4294967296: allowed: an integer in [0, 4294967295]"),
    # gymnasium's TypeError at the first make
    (
        ("+task.env_kwargs.bogus=1",),
        "task.env_kwargs.bogus: unknown keyword argument of Pendulum-v1; allowed: "
        "disable_env_checker, g, max_episode_steps, render_mode",
    ),
    (
        ("task=hopper", "+task.env_kwargs.healthy_rewrd=2"),
        "task.env_kwargs.healthy_rewrd: unknown keyword argument of Hopper-v5; allowed: ",
    ),
]


@pytest.mark.parametrize(("overrides", "expected"), ISSUE34_REFUSALS)
def test_issue34_bad_inputs_are_refused_before_any_work(overrides, expected):
    message = refusal(*overrides)
    assert expected in message
    assert message.count("allowed") == 1  # one error per bad value


def test_env_kwargs_the_constructor_takes_are_accepted():
    for overrides in [
        ("+task.env_kwargs.g=9.81",),
        ("task=hopper", "+task.env_kwargs.frame_skip=4"),
    ]:
        check_config(composed(*overrides), overrides=list(overrides))
    assert "healthy_reward" in utils.env_kwarg_names("Hopper-v5")  # HopperEnv's own
    assert "width" in utils.env_kwarg_names("Hopper-v5")  # MujocoEnv's (via **kwargs)


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (
            ("preset=mbpo", "true_gain=true"),
            "true_gain: preset mbpo has no planner (preset.inner_loop=policy); planner/true_gain* "
            "replay DMD-MPC's plans (preset.inner_loop=planner: preset=demorl or preset=mopac): "
            "not logged",
        ),
        (("preset=sac", "true_gain=true"), "true_gain: preset sac has no planner"),
        (
            ("preset=sac", "diagnostics=true"),
            "diagnostics: preset sac has no world model (preset.inner_loop=none); data/label_* "
            "and data/critic_* are measured each model round (preset=mbpo, demorl or mopac): "
            "not logged",
        ),
    ],
)
def test_a_measurement_the_preset_cannot_make_says_why_it_is_not_logged(
    overrides, expected, capsys
):
    """Issue 34: these logged nothing and said nothing (an unsupported task said so)."""
    import torch

    from torchrl_demorl.data import make_transition_buffer

    cfg = composed("scale=tiny", *overrides)
    check_config(cfg, overrides=list(overrides))
    env = utils.make_env(cfg, seed=0, device=torch.device("cpu"))
    actor, loss, _, _ = utils.make_sac(cfg, env, torch.device("cpu"))
    d_env = make_transition_buffer(10)
    utils.make_model_based(cfg, env, actor, loss, torch.device("cpu"), d_env)
    utils.make_diagnostics_replays(cfg)
    assert expected in capsys.readouterr().out


#: the tiny demorl planner block as 0.2 wrote it, flat (issue 33 grouped it), before issue 18's
#: and 20's planner keys (terminal_value_critic, noise_beta, ...) were added
FLAT_TINY_PLANNER = {
    "utility": "cem",
    "elite_fraction": 0.1,
    "weighting": "return",
    "temperature": 1.0,
    "alpha": 1.0,
    "num_candidates": 16,
    "action_std": None,
    "std_source": "fixed",
    "optim_steps": 5,
    "sample_shift": False,
    "terminal_value": True,
    "max_batch_elements": 200000,
    "scoring": "mean",
    "execution": "open_loop",
    "never_worse": True,
    "max_start_states": None,
}


def _run_written_before_the_stored_data_keys(run_dir: Path, cfg) -> dict:
    """A checkpoint whose config lacks the 5 keys added since (issue 18), with 0.2's flat planner
    block without the 8 planner keys added by issues 18 and 20."""
    import torch
    from schema import ADDED_KEYS

    stored = plain(cfg)
    for key in ADDED_KEYS:
        *sections, name = key.split(".")
        node = stored
        for section in sections:
            node = node[section]
        del node[name]
    stored["preset"]["planner"] = dict(FLAT_TINY_PLANNER)
    run_dir.mkdir(parents=True, exist_ok=True)
    torch.save({"format": run_files.CHECKPOINT_FORMAT, "config": stored}, run_dir / "checkpoint.pt")
    return stored


def test_a_run_written_before_the_stored_data_keys_resumes_with_their_old_behaviour(
    tmp_path, capsys
):
    """Issue 34: refused, listing 13 keys as ``<absent> -> default``, each of whose defaults
    is what the old run did; issue 33: its flat planner block regrouped as 0.2 built it."""
    from learner import open_run

    cfg = composed("scale=tiny", "resume=true", f"run_dir={tmp_path}")
    _run_written_before_the_stored_data_keys(tmp_path, cfg)
    ckpt = open_run(cfg, tmp_path)
    out = capsys.readouterr().out
    assert "resuming a run written before 6 keys; taken as what it did without them" in out
    assert "preset.labels=selecting" in out and "preset.planner: 0.2's flat keys regrouped" in out
    assert ckpt["config"] == plain(cfg)  # recorded: the next checkpoint holds every key


def test_a_run_written_before_a_key_still_refuses_another_value_of_it(tmp_path):
    from learner import open_run

    cfg = composed("scale=tiny", "resume=true", f"run_dir={tmp_path}")
    _run_written_before_the_stored_data_keys(tmp_path, cfg)
    changed = composed(
        "scale=tiny", "resume=true", f"run_dir={tmp_path}", "preset.labels=independent",
        "preset.planner.proposal.covariance_step=0.5",
    )  # fmt: skip
    with pytest.raises(SystemExit) as info:
        open_run(changed, tmp_path)
    message = str(info.value)
    assert "refusing to resume" in message
    assert "preset.labels: <absent> -> independent" in message
    assert "preset.planner.proposal.covariance_step: 0.0 -> 0.5" in message
    assert message.count("<absent>") == 1  # the other 4 keys and the planner: their old behaviour


def test_wandb_online_without_an_api_key_is_refused_naming_the_ways_out(tmp_path, monkeypatch):
    """Issue 34: wandb's own error at the logger's creation, after the env and networks."""
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.delenv("WANDB_BASE_URL", raising=False)
    (tmp_path / "netrc").write_text("")
    monkeypatch.setenv("NETRC", str(tmp_path / "netrc"))
    online = ("logger.backend=wandb", "logger.wandb_mode=online")
    assert (
        "logger.wandb_mode=online: no W&B API key (WANDB_API_KEY is unset and ~/.netrc has no "
        "entry for api.wandb.ai); allowed: export WANDB_API_KEY=... (or run wandb login), or "
        "logger.wandb_mode=offline" in refusal(*online)
    )
    check_config(composed("logger.backend=wandb", "logger.wandb_mode=offline"))
    (tmp_path / "netrc").write_text("machine api.wandb.ai\n  login user\n  password k3y\n")
    check_config(composed(*online))  # wandb login's record
    (tmp_path / "netrc").write_text("")
    monkeypatch.setenv("WANDB_API_KEY", "k3y")
    check_config(composed(*online))


def test_a_resume_with_another_logger_backend_starts_that_backends_log(tmp_path, capsys):
    """Issue 34: a CSV-logged run resumed with wandb: "saved W&B logger state has no run ID"."""
    cfg = composed("logger.backend=wandb", "logger.wandb_mode=offline")
    csv_state = {"log_dir": "logs", "exp_name": "x", "_has_imported_moviepy": False}
    ckpt = {"config": {"logger": {"backend": "csv"}}, "progress": {"env_steps": 80}}
    ckpt["logger"] = csv_state
    assert run_files.resumed_logger_state(cfg, ckpt, tmp_path) is None
    assert (
        "logger.backend changed on resume (csv -> wandb): a new wandb log starts at env step 80"
        in capsys.readouterr().out
    )
    same = composed("logger.backend=csv")
    assert run_files.resumed_logger_state(same, ckpt, tmp_path) is csv_state  # kept: same backend


@pytest.mark.parametrize("kind", ["file", "proc"])
def test_a_run_dir_that_cannot_be_a_directory_is_refused_before_hydra(tmp_path, kind):
    """Issue 34: Hydra's own traceback (FileExistsError / PermissionError)."""
    if kind == "file":
        (tmp_path / "f").write_text("")
        path, expected = tmp_path / "f", "is a file, not a directory; allowed: a directory"
    else:
        path, expected = "/proc/x", "cannot be created ("
    with pytest.raises(SystemExit, match=re.escape(f"error: run_dir={path}: {expected}")):
        run_files.check_run_dir_argument(["scale=tiny", f"run_dir={path}"])
    run_files.check_run_dir_argument([f"run_dir={tmp_path / 'new'}"])
    assert (tmp_path / "new").is_dir()
