"""The recipe's typed configuration schema (pydantic v2), checked before any work is done.

Every key of ``recipes/config`` is declared here once, with its type and what is
allowed; :func:`check_config` validates a composed Hydra config against it and
raises one :class:`ConfigError` listing every problem by dotted path as
``key=value: allowed ...`` (unknown and missing keys too), before an environment
is built. The values live in the yaml files only: the schema has no defaults
(``= None`` only where a key may be absent, read as null), so it cannot drift.

The schema also says which keys *shape* a run and which only set its budget
(:data:`BUDGET_KEYS`): a resumed run must match the stored config on the
former (:func:`config_differences`).
"""

from __future__ import annotations

from types import NoneType, UnionType
from typing import Annotated, Literal, Union, get_args, get_origin

from omegaconf import DictConfig, ListConfig, OmegaConf
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from torchrl_demorl.planners._legacy import flat_planner_keys, grouped_planner_config
from torchrl_demorl.schedules import TruncatedLinearSchedule


def checked(tp, check, allowed: str):
    """``tp`` refused unless ``check(value)``, described as ``allowed``."""

    def validate(value):
        if not check(value):
            raise ValueError(allowed)
        return value

    return Annotated[tp, AfterValidator(validate), Field(description=allowed)]


def number(tp=float, *, ge=None, gt=None, le=None, lt=None, finite=False):
    """An int or float with bounds, described as ``an integer >= 1``, ``a number in (0, 1]``;
    ``finite``: ``inf`` refused too (``a finite number >= 0.0``), where it would silently
    give infinite losses or labels."""
    low = f"[{ge}" if ge is not None else (f"({gt}" if gt is not None else "")
    high = f"{le}]" if le is not None else (f"{lt})" if lt is not None else "")
    kind = "an integer" if tp is int else ("a finite number" if finite else "a number")
    text = f"{kind} in {low}, {high}" if high else f"{kind} {'>=' if ge is not None else '>'} "
    text += "" if high else low[1:]
    limits = (
        Field(ge=ge, gt=gt, le=le, lt=lt, allow_inf_nan=False)
        if finite
        else Field(ge=ge, gt=gt, le=le, lt=lt)
    )
    return Annotated[tp, limits, Field(description=text)]


def available_devices() -> list[str]:
    """The torch devices this machine can run on (``cpu`` first).

    Examples:
        >>> available_devices()[0]
        'cpu'
    """
    import torch

    devices = ["cpu"]
    for kind in ("cuda", "xpu"):
        backend = getattr(torch, kind, None)
        if backend is not None and backend.is_available():
            devices += [kind] + [f"{kind}:{i}" for i in range(backend.device_count())]
    return devices + (["mps"] if torch.backends.mps.is_available() else [])


def _is_available_device(spec: str) -> bool:
    """Parsed by torch, then its backend asked (``device=mps`` without MPS is refused here)."""
    import torch

    try:
        device = torch.device(spec)
    except (RuntimeError, TypeError):
        return False
    return device.type == "cpu" or str(device) in available_devices()


def _is_env_id(env_id: str) -> bool:
    import gymnasium

    import torchrl_demorl.robots  # noqa: F401  (registers the robot tasks)

    return env_id in gymnasium.envs.registry


def schedule(*, integer: bool, low: float, high: float | None = None):
    """A number or ``[epoch_a, epoch_b, y_a, y_b]`` whose values lie in ``[low, high]``."""
    from torchrl_demorl.schedules import TruncatedLinearSchedule

    def check(spec) -> bool:
        try:
            lo, hi = TruncatedLinearSchedule.from_spec(spec, integer=integer).bounds
        except (ValueError, TypeError):
            return False
        return lo >= low and (high is None or hi <= high)

    kind = int if integer else float
    bounds = f">= {low}" if high is None else f"in [{low}, {high}]"
    allowed = f"{'an integer' if integer else 'a number'} {bounds}, or [epoch_a, epoch_b, y_a, "
    return checked(kind | list[kind], check, allowed + "y_b] with epoch_a < epoch_b")


Count = number(int, ge=1)
Positive = number(gt=0)
Fraction = number(gt=0.0, le=1.0)
Text = Annotated[str, Field(min_length=1), Field(description="a non-empty string")]


class Section(BaseModel):
    # strict: 1.5 is no integer, 0 no boolean, "3" no number; an unknown key is a typo
    model_config = ConfigDict(extra="forbid", strict=True)


class LinkBlock(Section):
    """The robot link's settings (``task.link`` of link tasks, read by ``recipes/hil.py``)."""

    spawn_server: bool
    watchdog: Positive
    max_torque: Fraction
    control_period: Positive
    weight_sync_seconds: Positive
    updates_per_round: Count
    model_time_share: number(gt=0.0, lt=1.0)
    log_capacity: Count
    learner_nice: number(int, ge=0, le=19)
    acting_timeout: Positive


class LinkEnvKwargs(Section):
    """``task.env_kwargs`` of a link task: ``RobotLinkEnv``'s keyword arguments."""

    host: Text
    port: number(int, ge=0, le=65535)  # 0: the port the spawned server picked
    timeout: Positive | None = None
    reset_timeout: Positive | None = None
    max_age: Positive | None = None
    estop_on_close: bool | None = None
    resend_every: Positive | None = None


class TaskBlock(Section):
    """The task: the real environment, its termination rule and the run's budget."""

    name: Text
    env_id: checked(str, _is_env_id, "a registered gymnasium env id")
    termination: Text  # the env id's rule (default), none, or a dotted path module.function
    env_kwargs: Annotated[dict, Field(description="a mapping of keyword arguments")] | None = None
    total_steps: Count
    epoch_steps: Count
    init_random_steps: number(int, ge=0)
    frames_per_batch: Count
    batch_size: Count
    buffer_size: Count
    eval_episodes: Count
    # step-info entries averaged per evaluation episode, logged as eval/<key> (Leg2R's
    # tracking_error); every step's info must hold each as a number
    eval_info: list[Text] | None = None
    max_episode_steps: Count
    target_entropy: Annotated[Literal["auto"] | float, Field(description="auto or a number")]
    link: LinkBlock | None = None


def _planner_config(block):
    """The planner block is a :class:`~torchrl_demorl.planners.DMDMPCPlannerConfig`: valid where
    the config builds (each bound checked once, by the object that reads it)."""
    import dataclasses
    import warnings

    from pydantic_core import PydanticCustomError

    from torchrl_demorl.planners import DMDMPCPlannerConfig

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # 0.2's keys: see migrate_config
            config = DMDMPCPlannerConfig.from_config(block)
        # the values live in the yaml files: a preset sets every one (gamma is SAC's)
        given = set(grouped_planner_config(block, warn=False))
        missing = sorted({f.name for f in dataclasses.fields(config)} - given - {"gamma"})
        if missing:
            raise ValueError(f"missing planner settings {', '.join(missing)}")
    except (TypeError, ValueError) as err:
        raise PydanticCustomError("planner_config", "{message}", {"message": str(err)}) from None
    return block


#: ``preset.planner``: DMDMPCPlannerConfig's settings (torchrl_demorl/planners/config.py), its
#: sections (utility, shift, proposal, stepper, iterations, tail, value) as its objects take them
PlannerConfig = Annotated[
    dict,
    AfterValidator(_planner_config),
    Field(description="a mapping of DMDMPCPlannerConfig's settings"),
]


class PresetBlock(Section):
    """The algorithm: inner loop, its schedules and SAC's data mixing (data, not names)."""

    name: Text
    # planner: DMD-MPC on the model; policy: the policy's own rollouts (MBPO); none: no model
    inner_loop: Literal["planner", "policy", "none"]
    planner: PlannerConfig | None = None
    horizon: schedule(integer=True, low=1)
    start_states: schedule(integer=True, low=1)
    retain_epochs: Count
    reinit_d_mpc: bool
    model_train_every: Count
    real_ratio: schedule(integer=False, low=0.0, high=1.0)
    utd_ratio: Count
    # TD3+BC's term toward D_MPC's planned actions (PlannedActionConstraint); 0: off
    planned_action_weight: number(ge=0.0, finite=True)
    # what the inner loop stores into D_MPC (torchrl_demorl.collectors.stored_data)
    labels: Literal["selecting", "independent", "elite_mean", "pessimistic"]
    label_penalty: number(ge=0.0, finite=True)  # MOPO's lambda, read by labels=pessimistic
    stored_actions: Literal[
        "plan", "plan_with_policy_noise", "policy_at_planned_states", "plan_and_policy",
        "policy_twice",
    ]  # fmt: skip
    store_steps: Count | None = None  # null: every step of each rollout

    @model_validator(mode="before")
    @classmethod
    def _planner_only_where_read(cls, data):
        """The planner block is checked only where the inner loop reads it (then in full)."""
        if isinstance(data, dict):
            planning = data.get("inner_loop") == "planner"
            data = {**data, "planner": (data.get("planner") or {}) if planning else None}
        return data


class SacBlock(Section):
    hidden_sizes: Annotated[
        list[Count], Field(min_length=1), Field(description="a non-empty list of integers >= 1")
    ]
    lr: Positive
    alpha_lr: Positive
    gamma: Fraction
    polyak: number(ge=0.0, lt=1.0)


class ModelBlock(Section):
    num_members: Count
    num_elites: Count
    hidden_features: Count
    num_hidden_layers: Count
    propagation: Literal["ts1", "expectation", "member"]
    lr: Positive
    batch_size: Count
    holdout_ratio: number(gt=0.0, lt=1.0)
    patience: Count
    min_steps_per_epoch: Count
    max_epochs: Count | None = None
    max_seconds: Positive | None = None  # a wall-time guard (runs then do not repeat exactly)


class LoggerBlock(Section):
    backend: Literal["csv", "wandb", "tensorboard", "none"]
    project: Text
    wandb_mode: Literal["offline", "online", "disabled"]


class RecipeConfig(Section):
    task: TaskBlock
    preset: PresetBlock
    sac: SacBlock
    model: ModelBlock
    logger: LoggerBlock
    seed: number(int, ge=0, le=2**32 - 1)  # NumPy's seeds: 0 to 2**32 - 1
    device: checked(
        str,
        _is_available_device,
        "a torch device string that this machine has: " + ", ".join(available_devices()),
    )
    resume: Annotated[bool | Literal["auto"], Field(description="true, false or auto")]
    overwrite: bool
    act_with_planner: bool
    compile: bool
    threads: Count | None = None
    run_dir: Text
    max_run_seconds: Positive | None = None  # like SIGTERM at that wall time: save and exit
    true_gain: bool  # log planner/true_gain: plans and policy replayed in the real simulator
    true_gain_states: Count
    diagnostics: bool  # log data/label_* and data/critic_* each round (the real simulator)
    diagnostics_states: Count


#: Keys that set a run's budget or bookkeeping, not what it computes: a resumed run may
#: change them (they are printed). Every other key must match the stored config.
BUDGET_KEYS = tuple(
    "task.total_steps task.eval_episodes threads logger.backend logger.project "
    "logger.wandb_mode resume overwrite run_dir device compile max_run_seconds true_gain "
    "true_gain_states diagnostics diagnostics_states".split()
)


#: Keys added to the config after runs were written without them, each with the value that
#: reproduces what a run without the key did. Resuming such a run accepts the absent key where
#: the current value is that one (and the next checkpoint records it): see
#: :func:`migrate_config`. Any other value is a run-shaping difference, refused.
ADDED_KEYS = {
    # issue 18: what the inner loop stores into D_MPC, and SAC's planned-action term
    "preset.labels": "selecting",
    "preset.label_penalty": 1.0,
    "preset.stored_actions": "plan",
    "preset.store_steps": None,
    "preset.planned_action_weight": 0.0,
    # preset.planner's keys added by issues 18 and 20 (terminal_value_critic, _samples,
    # policy_tail_steps, noise_beta, population_decay, elite_carry_*, early_stop_tolerance) are
    # filled by the regrouping of the flat block (issue 33: :func:`migrate_config`), with the
    # values that reproduce a run without them
}


def migrate_config(stored: dict, current: dict) -> tuple[dict, list[str]]:
    """``stored`` with each of :data:`ADDED_KEYS` it lacks filled in, where ``current`` holds
    that key's old-behaviour value; and the keys filled (``key=value``).

    A key is filled only where its section exists in ``stored`` (a preset without a planner
    block gets no planner keys) and ``current`` has the value a run without it had; otherwise
    it stays absent and :func:`config_differences` lists it.

    Examples:
        >>> stored = {"preset": {"name": "demorl"}}
        >>> migrate_config(stored, {"preset": {"name": "demorl", "labels": "selecting"}})
        ({'preset': {'name': 'demorl', 'labels': 'selecting'}}, ['preset.labels=selecting'])
        >>> migrate_config(stored, {"preset": {"name": "demorl", "labels": "independent"}})[1]
        []
    """
    import copy

    migrated, filled = copy.deepcopy(stored), []
    planner = (migrated.get("preset") or {}).get("planner")
    if isinstance(planner, dict) and flat_planner_keys(planner):
        # issue 33: a run written with 0.2's flat planner keys, regrouped into the sections of
        # DMDMPCPlannerConfig as they were built (an absent key: the value of a run without it)
        migrated["preset"]["planner"] = grouped_planner_config(planner, warn=False, complete=True)
        filled.append("preset.planner: 0.2's flat keys regrouped into sections")
    flat_now = _flatten(current)
    for key, old in ADDED_KEYS.items():
        *sections, name = key.split(".")
        node = migrated
        for section in sections:
            node = node.get(section) if isinstance(node, dict) else None
        if not isinstance(node, dict) or name in node or key not in flat_now:
            continue
        now = flat_now[key]
        if now == old and isinstance(now, bool) == isinstance(old, bool):  # True is not 1
            node[name] = old
            filled.append(f"{key}={old}")
    return migrated, filled


def check_planner_override_keys(argv: list[str]) -> None:
    """0.2's flat planner keys on the command line (``preset.planner.optim_steps=3``), refused
    before Hydra composes (which would say only that the key is not in the config), each with
    the key that replaces it (issue 33: the block is grouped as the planner's objects are).

    Examples:
        >>> check_planner_override_keys(["preset.planner.optim_steps=3"])
        Traceback (most recent call last):
        ...
        SystemExit: error: preset.planner.optim_steps=3: 0.2's flat planner key; write preset.planner.iterations.steps (CHANGELOG.md)
    """
    from torchrl_demorl.planners._legacy import FLAT_PLANNER_KEYS

    lines = []
    for arg in argv:
        key, _, value = arg.partition("=")
        name = key.lstrip("+~").removeprefix("preset.planner.")
        if name == key.lstrip("+~") or name not in FLAT_PLANNER_KEYS:
            continue
        if name in ("utility", "shift") and value.lstrip().startswith("{"):
            continue  # the section itself
        lines.append(
            f"{arg}: 0.2's flat planner key; write preset.planner.{FLAT_PLANNER_KEYS[name]}"
        )
    if lines:
        raise SystemExit("error: " + "\n  ".join(lines) + " (CHANGELOG.md)")


class ConfigError(ValueError):
    """A configuration value that is refused, with the key, the value and what is allowed."""


def describe(tp, metadata=()) -> str:
    """What a type allows, in words (``an integer >= 1``, ``one of cem, mppi``, ...)."""
    if get_origin(tp) is Annotated:
        tp, *extra = get_args(tp)
        metadata = (*metadata, *extra)
    text = next((m.description for m in metadata if getattr(m, "description", None)), None)
    args = get_args(tp)
    if text is not None:
        return text
    if get_origin(tp) in (Union, UnionType):
        text = " or ".join(describe(a) for a in args if a is not NoneType)
        return f"null or {text}" if NoneType in args else text
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(map(str, args)) if len(args) > 1 else str(args[0])
    if _is_model(tp):
        return f"a mapping of {sorted(tp.model_fields)}"
    return {bool: "true or false", str: "a string", dict: "a mapping"}.get(tp, str(tp))


def schema_problems(model: type[BaseModel], node, prefix: str = "") -> list[str]:
    """Every problem of ``node`` against ``model``, one line per dotted key."""
    try:
        model.model_validate(node)
    except ValidationError as err:
        lines = {}
        for error in err.errors():
            key, line = _problem(error, model, node, prefix)
            lines.setdefault(key, line)  # one line per key (a union reports each branch)
        return list(lines.values())
    return []


def _problem(error: dict, model: type[BaseModel], value, prefix: str) -> tuple[str, str]:
    """A pydantic error -> ``(dotted key, one line)`` in the recipe's words."""
    path, info = [], None
    for part in error["loc"]:  # down to the field; deeper parts are union branches, items
        if model is None or part not in model.model_fields:
            break
        path.append(part)
        info = model.model_fields[part]
        value = value.get(part) if isinstance(value, dict) else None
        models = [a for a in (info.annotation, *get_args(info.annotation)) if _is_model(a)]
        model = models[0] if models else None
    key = prefix + ".".join(path)
    if error["type"] == "extra_forbidden":
        section = key or prefix.rstrip(".") or "the config"
        key = f"{key}.{error['loc'][-1]}" if path else f"{prefix}{error['loc'][-1]}"
        return key, f"{key}: unknown key; allowed keys of {section}: " + ", ".join(
            sorted(model.model_fields)
        )
    if error["type"] == "planner_config":  # DMDMPCPlannerConfig's own message, naming the key
        where = "torchrl_demorl/planners/config.py"
        return key, f"{key}: {error['msg']} (allowed: what its object accepts, {where})"
    allowed = info.description or describe(info.annotation, info.metadata)
    if error["type"] == "missing":
        return key, f"{key}: missing; allowed: {allowed}"
    return key, f"{key}={value!r}: allowed: {allowed}"


def _is_model(tp) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def plain(cfg: DictConfig | dict) -> dict:
    """The resolved config as plain Python containers."""
    if isinstance(cfg, DictConfig | ListConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def check_config(cfg: DictConfig | dict, *, overrides: list[str] | None = None) -> None:
    """Refuse a bad configuration before any work, naming every bad key and value.

    Args:
        cfg: the composed config.
        overrides: the command-line overrides (Hydra's ``task`` overrides); an
            override of a value that the chosen inner loop does not read is
            refused rather than ignored.

    Raises:
        ConfigError: one message, one line per problem.

    Examples:
        >>> cfg = {"task": {"total_steps": "abc"}}
        >>> try:
        ...     check_config(cfg)
        ... except ConfigError as err:
        ...     print([line for line in str(err).splitlines() if "total_steps" in line][0])
          task.total_steps='abc': allowed: an integer >= 1
    """
    try:
        node = plain(cfg)
    except Exception as err:  # an interpolation that does not resolve
        raise ConfigError(f"invalid configuration: {err}") from err
    lines = schema_problems(RecipeConfig, node) or _cross_checks(node, overrides or [])
    if lines:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(lines))


def _cross_checks(c: dict, overrides: list[str]) -> list[str]:
    """Relations between keys (each key alone is valid)."""
    from utils import env_kwargs_problem, termination_problem, wandb_key_problem

    t, p, m = c["task"], c["preset"], c["model"]
    batch = t["frames_per_batch"]
    rules = [
        (
            t["total_steps"] <= t["init_random_steps"],
            f"task.total_steps={t['total_steps']}: allowed: more than task.init_random_steps="
            f"{t['init_random_steps']} (no learning step would run)",
        ),
        *(
            (
                t[key] % batch != 0,
                f"task.{key}={t[key]}: allowed: a multiple of task.frames_per_batch={batch} "
                "(steps are collected in batches)",
            )
            for key in ("total_steps", "epoch_steps")
        ),
        (
            p["inner_loop"] != "none" and p["model_train_every"] % batch != 0,
            f"preset.model_train_every={p['model_train_every']}: allowed: a multiple of "
            f"task.frames_per_batch={batch}",
        ),
        (
            m["num_elites"] > m["num_members"],
            f"model.num_elites={m['num_elites']}: allowed: at most "
            f"model.num_members={m['num_members']}",
        ),
        (
            p["inner_loop"] == "none" and any(v != 1.0 for v in _values(p["real_ratio"])),
            f"preset.real_ratio={p['real_ratio']}: allowed: 1.0 with preset.inner_loop=none "
            "(no D_MPC)",
        ),
        (
            p["inner_loop"] != "none" and _one_buffer_alone(p["real_ratio"], t["batch_size"]),
            f"preset.real_ratio={p['real_ratio']}: allowed: a share of task.batch_size="
            f"{t['batch_size']} that rounds to at least one real and one imagined row, or "
            "0 or 1 (MixedReplayBuffer refuses a share that rounds to one buffer alone)",
        ),
        (
            p["inner_loop"] != "none" and max(_values(p["horizon"])) > t["max_episode_steps"],
            f"preset.horizon={p['horizon']}: allowed: at most task.max_episode_steps="
            f"{t['max_episode_steps']} (a model rollout longer than an episode)",
        ),
        (
            p["inner_loop"] != "none"
            and p["store_steps"] is not None
            and p["store_steps"] > _largest_horizon(p["horizon"], t),
            f"preset.store_steps={p['store_steps']}: allowed: at most the run's largest "
            f"horizon, {_largest_horizon(p['horizon'], t)} (preset.horizon={p['horizon']}), or "
            "null to store every step",
        ),
        (
            c["act_with_planner"] and p["inner_loop"] != "planner",
            "act_with_planner=true: allowed only with preset.inner_loop=planner "
            f"(preset {p['name']} has inner_loop={p['inner_loop']})",
        ),
        (
            c["overwrite"] and c["resume"] is not False,
            f"overwrite=true with resume={str(c['resume']).lower()}: contradictory (overwrite "
            "deletes the checkpoint that resume would continue); allowed: overwrite=true with "
            "resume=false to start over, or resume=true/auto without overwrite",
        ),
        (
            p["inner_loop"] == "policy" and p["stored_actions"] != "plan",
            f"preset.stored_actions={p['stored_actions']}: allowed: plan with "
            "preset.inner_loop=policy (the policy's rollout already stores its sampled actions; "
            "the other choices change planned actions: inner_loop=planner)",
        ),
    ]
    link = t.get("link")
    if link is not None:
        port = (t.get("env_kwargs") or {}).get("port")
        rules.append(
            (
                port == 0 and link["spawn_server"] is False,
                "task.env_kwargs.port=0 with task.link.spawn_server=false (0 is the port a "
                "spawned server picks; nothing would answer): allowed: the robot's UDP port in "
                "[1, 65535], or task.link.spawn_server=true",
            )
        )
        rules.append(
            (
                link["log_capacity"] < t["total_steps"],
                f"task.link.log_capacity={link['log_capacity']}: allowed: at least "
                f"task.total_steps={t['total_steps']} (the circular log would overwrite real "
                "transitions before the learner reads them, and a resume reads the whole "
                "log back)",
            )
        )
    problems = [message for broken, message in rules if broken]
    problems += termination_problem(t["termination"], t["env_id"])
    problems += wandb_key_problem(c["logger"])
    if t.get("link") is not None:  # a link task: env_kwargs are RobotLinkEnv's
        problems += schema_problems(LinkEnvKwargs, t.get("env_kwargs") or {}, "task.env_kwargs.")
    else:
        problems += env_kwargs_problem(t["env_id"], t.get("env_kwargs"))
    return problems + _unread_overrides(p, overrides)


def _largest_horizon(horizon, task: dict) -> int:
    """The largest horizon the run reaches (ModelBasedImagination sizes D_MPC by it)."""
    schedule = TruncatedLinearSchedule.from_spec(horizon, integer=True)
    return int(max(schedule(0), schedule(task["total_steps"] // task["epoch_steps"])))


def _values(spec) -> list:
    return spec[2:] if isinstance(spec, list) else [spec]


def _one_buffer_alone(real_ratio, batch_size: int) -> bool:
    """Whether a value of the real-ratio schedule (its ends bound it) rounds to one buffer."""
    return any(
        0.0 < r < 1.0 and round(r * batch_size) in (0, batch_size) for r in _values(real_ratio)
    )


def _unread_overrides(preset: dict, overrides: list[str]) -> list[str]:
    """An override of a value that is never read is refused, not ignored."""
    inner = preset["inner_loop"]
    unread = {"policy": ["preset.planner."], "none": ["preset.planner.", "model."]}.get(inner, [])
    if inner == "none":
        keys = ("horizon", "start_states", "retain_epochs", "reinit_d_mpc", "model_train_every")
        keys += ("planned_action_weight",)  # no D_MPC rows to constrain on
        keys += ("labels", "label_penalty", "stored_actions", "store_steps")
        unread += [f"preset.{k}" for k in keys]
    problems = []
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        if any(key == u or key.startswith(u) or f"{key}." == u for u in unread):
            problems.append(
                f"{override}: has no effect with preset.inner_loop={inner} (preset "
                f"{preset['name']}); allowed: set preset.inner_loop=planner (or choose "
                "preset=demorl / preset=mopac) to run the planner"
            )
        elif key == "preset.label_penalty" and preset["labels"] != "pessimistic":
            problems.append(
                f"{override}: has no effect with preset.labels={preset['labels']}; allowed: "
                "set preset.labels=pessimistic (the only labels that read it)"
            )
        elif inner == "planner":
            problems += _unread_planner_override(preset["planner"], key, override)
    return problems


def _unread_planner_override(planner: dict, key: str, override: str) -> list[str]:
    """A planner value that the block's other settings make unread: the later iterations'
    options with one iteration per round (another utility's or shift's knob, or the terminal
    value's without one, cannot be set: a section holds its own object's settings only)."""
    iterations = planner.get("iterations") or {}
    if iterations.get("steps") != 1:  # both act from the second iteration of a round on
        return []
    names = [f"preset.planner.iterations.{name}" for name in ("population", "early_stop")]
    if not any(key == name or key.startswith(f"{name}.") for name in names):
        return []
    return [
        f"{override}: has no effect with preset.planner.iterations.steps=1 (one iteration per "
        "round); allowed: set preset.planner.iterations.steps >= 2"
    ]


def config_differences(stored: dict, current: dict) -> tuple[list[str], list[str]]:
    """``(run-shaping, budget-only)`` keys whose values differ between two configs.

    Examples:
        >>> a = {"seed": 0, "task": {"total_steps": 100}}
        >>> config_differences(a, {"seed": 1, "task": {"total_steps": 200}})
        (['seed: 0 -> 1'], ['task.total_steps: 100 -> 200'])
    """
    flat_a, flat_b = _flatten(stored), _flatten(current)
    shaping, budget = [], []
    for key in sorted(set(flat_a) | set(flat_b)):
        a, b = flat_a.get(key, "<absent>"), flat_b.get(key, "<absent>")
        if a != b:
            (budget if key in BUDGET_KEYS else shaping).append(f"{key}: {a} -> {b}")
    return shaping, budget


def _flatten(node, prefix: str = "") -> dict:
    if isinstance(node, dict):
        return {
            k: v
            for key, value in node.items()
            for k, v in _flatten(value, f"{prefix}{key}.").items()
        }
    return {prefix.rstrip("."): node}
