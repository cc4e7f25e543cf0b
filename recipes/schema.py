"""The recipe's typed configuration schema, checked before any work is done.

Every key of ``recipes/config`` is declared here once, with its type and what
is allowed; :func:`check_config` walks a composed Hydra config against it and
raises one :class:`ConfigError` listing every bad value as
``key=value: allowed ...`` (and every unknown key), before an environment is
built. Dataclasses rather than Hydra structured configs: OmegaConf cannot type
the "number or ``[epoch_a, epoch_b, y_a, y_b]``" schedules, and its own errors
stop at the first bad key with a message that does not say what is allowed.

The schema also says which keys *shape* a run and which only set its budget
(:data:`BUDGET_KEYS`): a resumed run must match the stored config on the
former (:func:`config_differences`).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

# --------------------------------------------------------------------------------------
# checks: (predicate, what is allowed)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def int_at_least(low: int):
    return (lambda v: _is_int(v) and v >= low), f"an integer >= {low}"


def optional_int_at_least(low: int):
    return (lambda v: v is None or (_is_int(v) and v >= low)), f"null or an integer >= {low}"


def positive():
    return (lambda v: _is_num(v) and v > 0), "a number > 0"


def optional_positive():
    return (lambda v: v is None or (_is_num(v) and v > 0)), "null or a number > 0"


def in_range(low: float, high: float, *, low_open: bool = False, high_open: bool = False):
    def check(v) -> bool:
        if not _is_num(v):
            return False
        return (low < v if low_open else low <= v) and (v < high if high_open else v <= high)

    lo, hi = ("(" if low_open else "["), (")" if high_open else "]")
    return check, f"a number in {lo}{low}, {high}{hi}"


def one_of(*choices):
    return (lambda v: v in choices), "one of " + ", ".join(map(str, choices))


def boolean():
    return (lambda v: isinstance(v, bool)), "true or false"


def string():
    return (lambda v: isinstance(v, str) and v != ""), "a non-empty string"


def schedule(*, integer: bool, low: float, high: float | None = None):
    """A number or ``[epoch_a, epoch_b, y_a, y_b]`` whose values lie in ``[low, high]``."""
    from torchrl_demorl.schedules import TruncatedLinearSchedule

    def check(v) -> bool:
        spec = list(v) if isinstance(v, list | tuple) else v
        if isinstance(spec, bool) or not (_is_num(spec) or isinstance(spec, list)):
            return False
        if isinstance(spec, list) and not all(_is_num(x) for x in spec):
            return False
        if integer and not all(float(x).is_integer() for x in _values(spec)):
            return False
        try:
            sched = TruncatedLinearSchedule.from_spec(spec, integer=integer)
        except (ValueError, TypeError):
            return False
        lo, hi = sched.bounds
        return lo >= low and (high is None or hi <= high)

    kind = "an integer" if integer else "a number"
    bounds = f">= {low}" if high is None else f"in [{low}, {high}]"
    return check, f"{kind} {bounds}, or [epoch_a, epoch_b, y_a, y_b] with epoch_a < epoch_b"


def _values(spec):
    return spec[2:] if isinstance(spec, list) else [spec]


def int_list():
    return (
        lambda v: (
            isinstance(v, list | tuple) and len(v) > 0 and all(_is_int(x) and x >= 1 for x in v)
        )
    ), "a non-empty list of integers >= 1"


def target_entropy():
    return (lambda v: v == "auto" or _is_num(v)), "auto or a number"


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
    if torch.backends.mps.is_available():
        devices.append("mps")
    return devices


def _device_problem(spec: str) -> bool:
    """Whether ``spec`` is not a torch device this machine has (parsed, then its backend asked)."""
    import torch

    try:
        device = torch.device(spec)
    except (RuntimeError, TypeError):
        return True
    return device.type != "cpu" and str(device) not in available_devices()


def device():
    return (lambda v: isinstance(v, str) and not _device_problem(v)), (
        "a torch device string that this machine has: " + ", ".join(available_devices())
    )


def resume_value():
    return (lambda v: v in (True, False, "auto")), "true, false or auto"


def anything():
    return (lambda v: True), "anything"


def mapping():
    return (lambda v: v is None or isinstance(v, dict)), "a mapping of keyword arguments"


def K(default, check, doc: str = ""):
    """A schema field: default, ``(predicate, allowed)`` and a one-line description."""
    predicate, allowed = check
    return field(
        default_factory=lambda: default,
        metadata={"check": predicate, "allowed": allowed, "doc": doc},
    )


def S(cls):
    """A nested schema section."""
    return field(default_factory=cls)


# --------------------------------------------------------------------------------------
# the schema


@dataclass
class TaskSchema:
    """The task: the real environment, its termination rule and the run's budget."""

    name: str = K("", string())
    env_id: str = K("", string())
    # an env id with a known termination function, "none", or a dotted path module.function
    termination: str = K("", string(), "model termination rule")
    env_kwargs: Any = K(None, mapping())
    total_steps: int = K(1, int_at_least(1))
    epoch_steps: int = K(1, int_at_least(1))
    init_random_steps: int = K(0, int_at_least(0))
    frames_per_batch: int = K(1, int_at_least(1))
    batch_size: int = K(256, int_at_least(1))
    buffer_size: int = K(1_000_000, int_at_least(1))
    eval_episodes: int = K(1, int_at_least(1))
    max_episode_steps: int = K(1000, int_at_least(1))
    target_entropy: Any = K("auto", target_entropy())
    # the robot link's settings (recipes/hil.py; null elsewhere)
    link: Any = K(None, mapping())


@dataclass
class PlannerSchema:
    """DMD-MPC's settings (``preset.inner_loop: planner``)."""

    utility: str = K("cem", one_of("cem", "mppi"))
    elite_fraction: float = K(0.1, in_range(0.0, 1.0, low_open=True))
    weighting: str = K("return", one_of("return", "uniform"))
    temperature: float = K(1.0, positive())
    alpha: float = K(1.0, in_range(0.0, 1.0))
    num_candidates: int = K(100, int_at_least(2))
    # std of the sampling distribution in action units (null: a quarter of the action range)
    action_std: Any = K(None, optional_positive())
    std_source: str = K("fixed", one_of("fixed", "policy"))
    optim_steps: int = K(5, int_at_least(1))
    sample_shift: bool = K(False, boolean())
    terminal_value: bool = K(True, boolean())
    max_batch_elements: int = K(200_000, int_at_least(1))
    # how candidates are scored (null: the planner's default for the model env)
    scoring: Any = K(None, one_of(None, "sample", "mean", "elite_mean"))
    execution: str = K("open_loop", one_of("open_loop", "feedback"))
    never_worse: bool = K(True, boolean(), "keep a plan only where it beats the policy's")
    # a compute budget: cap on the start states per round (null: the schedule as given)
    max_start_states: Any = K(None, optional_int_at_least(1))


@dataclass
class PresetSchema:
    """The algorithm: inner loop, its schedules and SAC's data mixing (data, not names)."""

    name: str = K("", string())
    # planner: DMD-MPC on the model; policy: the policy's own rollouts (MBPO); none: no model
    inner_loop: str = K("planner", one_of("planner", "policy", "none"))
    planner: PlannerSchema = S(PlannerSchema)
    horizon: Any = K(1, schedule(integer=True, low=1), "rollout length schedule")
    start_states: Any = K(400, schedule(integer=True, low=1), "rollouts per model round")
    retain_epochs: int = K(1, int_at_least(1), "epochs of rollouts D_MPC keeps")
    reinit_d_mpc: bool = K(False, boolean(), "empty D_MPC before each round")
    model_train_every: int = K(250, int_at_least(1))
    real_ratio: Any = K(0.05, schedule(integer=False, low=0.0, high=1.0))
    utd_ratio: int = K(20, int_at_least(1), "SAC updates per real step")


@dataclass
class SacSchema:
    hidden_sizes: list = K([256, 256], int_list())
    lr: float = K(3e-4, positive())
    alpha_lr: float = K(3e-4, positive())
    gamma: float = K(0.99, in_range(0.0, 1.0, low_open=True))
    polyak: float = K(0.995, in_range(0.0, 1.0, high_open=True))


@dataclass
class ModelSchema:
    num_members: int = K(7, int_at_least(1))
    num_elites: int = K(5, int_at_least(1))
    hidden_features: int = K(200, int_at_least(1))
    num_hidden_layers: int = K(4, int_at_least(1))
    propagation: str = K("ts1", one_of("ts1", "expectation", "member"))
    lr: float = K(1e-3, positive())
    batch_size: int = K(256, int_at_least(1))
    holdout_ratio: float = K(0.2, in_range(0.0, 1.0, low_open=True, high_open=True))
    patience: int = K(5, int_at_least(1))
    min_steps_per_epoch: int = K(50, int_at_least(1))
    max_epochs: Any = K(None, optional_int_at_least(1))
    # a wall-time guard (off by default: runs with it on do not repeat exactly)
    max_seconds: Any = K(None, optional_positive())


@dataclass
class LoggerSchema:
    backend: str = K("csv", one_of("csv", "wandb", "tensorboard", "none"))
    project: str = K("torchrl_demorl", string())
    wandb_mode: str = K("offline", one_of("offline", "online", "disabled"))


@dataclass
class ConfigSchema:
    task: TaskSchema = S(TaskSchema)
    preset: PresetSchema = S(PresetSchema)
    sac: SacSchema = S(SacSchema)
    model: ModelSchema = S(ModelSchema)
    logger: LoggerSchema = S(LoggerSchema)
    seed: int = K(0, int_at_least(0))
    device: str = K("cpu", device())
    resume: Any = K(False, resume_value())
    overwrite: bool = K(False, boolean())
    act_with_planner: bool = K(False, boolean())
    compile: bool = K(False, boolean())
    threads: Any = K(None, optional_int_at_least(1))
    run_dir: str = K("", string())
    # a wall-clock stop for the whole run (null: none); like SIGTERM, it saves and exits
    max_run_seconds: Any = K(None, optional_positive())
    # log planner/true_gain each round: plans and policy replayed in the real simulator
    # (tasks whose simulator state can be set from an observation; measurement only)
    true_gain: bool = K(False, boolean())
    true_gain_states: int = K(32, int_at_least(1), "start states replayed per round")


#: Keys that set a run's budget or bookkeeping, not what it computes: a resumed run may
#: change them (they are printed). Every other key must match the stored config.
BUDGET_KEYS = (
    "task.total_steps",
    "task.eval_episodes",
    "threads",
    "logger.backend",
    "logger.project",
    "logger.wandb_mode",
    "resume",
    "overwrite",
    "run_dir",
    "device",
    "compile",
    "max_run_seconds",
    "true_gain",
    "true_gain_states",
)


class ConfigError(ValueError):
    """A configuration value that is refused, with the key, the value and what is allowed."""


def _walk(schema, node, prefix: str, problems: list[str]) -> None:
    names = {f.name for f in fields(schema)}
    if not isinstance(node, dict):
        problems.append(f"{prefix.rstrip('.')}={node!r}: allowed: a mapping of {sorted(names)}")
        return
    for key in node:
        if key not in names:
            problems.append(
                f"{prefix}{key}: unknown key; allowed keys of {prefix.rstrip('.') or 'the config'}:"
                f" {', '.join(sorted(names))}"
            )
    for f in fields(schema):
        value = node.get(f.name, None)
        key = f"{prefix}{f.name}"
        sub = f.default_factory()
        if is_dataclass(sub):
            if key == "preset.planner" and node.get("inner_loop") != "planner":
                continue  # not read: the inner loop is the policy's rollouts, or there is none
            _walk(type(sub), value if value is not None else {}, f"{key}.", problems)
            continue
        if f.name not in node and sub is None:
            continue  # optional (null by default)
        if f.name not in node:
            problems.append(f"{key}: missing; allowed: {f.metadata['allowed']}")
            continue
        if not f.metadata["check"](value):
            problems.append(f"{key}={value!r}: allowed: {f.metadata['allowed']}")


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
    problems: list[str] = []
    _walk(ConfigSchema, node, "", problems)
    if not problems:
        problems += _cross_checks(node, overrides or [])
    if problems:
        raise ConfigError("invalid configuration:\n  " + "\n  ".join(problems))


def _cross_checks(c: dict, overrides: list[str]) -> list[str]:
    """Relations between keys (each key alone is valid)."""
    t, p, m = c["task"], c["preset"], c["model"]
    problems = []
    if t["total_steps"] <= t["init_random_steps"]:
        problems.append(
            f"task.total_steps={t['total_steps']}: allowed: more than "
            f"task.init_random_steps={t['init_random_steps']} (no learning step would run)"
        )
    for key in ("total_steps", "epoch_steps"):
        if t[key] % t["frames_per_batch"]:
            problems.append(
                f"task.{key}={t[key]}: allowed: a multiple of "
                f"task.frames_per_batch={t['frames_per_batch']} (steps are collected in batches)"
            )
    if p["inner_loop"] != "none" and p["model_train_every"] % t["frames_per_batch"]:
        problems.append(
            f"preset.model_train_every={p['model_train_every']}: allowed: a multiple of "
            f"task.frames_per_batch={t['frames_per_batch']}"
        )
    if m["num_elites"] > m["num_members"]:
        problems.append(
            f"model.num_elites={m['num_elites']}: allowed: at most "
            f"model.num_members={m['num_members']}"
        )
    if p["inner_loop"] == "none":
        ratio = p["real_ratio"]
        if any(float(v) != 1.0 for v in _values(list(ratio) if isinstance(ratio, list) else ratio)):
            problems.append(
                f"preset.real_ratio={ratio}: allowed: 1.0 with preset.inner_loop=none (no D_MPC)"
            )
    if c["act_with_planner"] and p["inner_loop"] != "planner":
        problems.append(
            f"act_with_planner=true: allowed only with preset.inner_loop=planner "
            f"(preset {p['name']} has inner_loop={p['inner_loop']})"
        )
    problems += _termination_problem(t)
    if c["overwrite"] and c["resume"] is not False:
        problems.append(
            f"overwrite=true with resume={str(c['resume']).lower()}: contradictory (overwrite "
            "deletes the checkpoint that resume would continue); allowed: overwrite=true with "
            "resume=false to start over, or resume=true/auto without overwrite"
        )
    # An override of a value the inner loop never reads is refused, not ignored.
    unread = {"policy": ("preset.planner.",), "none": ("preset.planner.", "model.")}.get(
        p["inner_loop"], ()
    )
    if p["inner_loop"] == "none":
        unread += tuple(
            f"preset.{k}"
            for k in (
                "horizon",
                "start_states",
                "retain_epochs",
                "reinit_d_mpc",
                "model_train_every",
            )
        )
    if p["inner_loop"] == "planner" and p["planner"]["execution"] == "feedback":
        if p["planner"]["sample_shift"]:
            problems.append(
                "preset.planner.execution=feedback: allowed only with "
                "preset.planner.sample_shift=false (it plans offsets around the policy's mean)"
            )
    if p["inner_loop"] == "planner":  # values only one utility reads
        utility = p["planner"]["utility"]
        unread_by = {"mppi": ("elite_fraction", "weighting"), "cem": ("temperature",)}
        for name in unread_by[utility]:
            for override in overrides:
                if override.split("=", 1)[0].lstrip("+~") == f"preset.planner.{name}":
                    problems.append(
                        f"{override}: has no effect with preset.planner.utility={utility}; "
                        "allowed: "
                        + ("temperature" if utility == "mppi" else "elite_fraction, weighting")
                    )
    for override in overrides:
        key = override.split("=", 1)[0].lstrip("+~")
        if any(key == u or key.startswith(u) or f"{key}." == u for u in unread):
            problems.append(
                f"{override}: has no effect with preset.inner_loop={p['inner_loop']} "
                f"(preset {p['name']}); allowed: set preset.inner_loop=planner (or choose "
                "preset=demorl / preset=mopac) to run the planner"
            )
    return problems


def _termination_problem(task: dict) -> list[str]:
    from torchrl_demorl.models.termination import known_termination_ids

    spec, env_id = task["termination"], task["env_id"]
    try:
        resolve_termination(spec)
    except ValueError as err:
        return [f"task.termination={spec!r}: {err}"]
    if spec in known_termination_ids() and spec != env_id:
        # another env's rule reads another observation layout: wrong, or a late crash
        return [
            f"task.termination={spec!r}: {spec}'s rule, but the task's env is "
            f"task.env_id={env_id!r}; allowed: {env_id} (the env's own rule, what a task's "
            "termination defaults to), none, or a dotted path package.module.function (a "
            "deliberate other rule)"
        ]
    return []


def resolve_termination(spec: str):
    """``task.termination`` -> the termination function (or ``None``: never terminates).

    ``spec`` is an env id with a known termination function
    (``torchrl_demorl.models.termination``), ``none``, or a dotted path
    ``package.module.function`` to a function
    ``(observation, action, next_observation) -> bool [..., 1]``.

    Examples:
        >>> resolve_termination("none") is None
        True
        >>> resolve_termination("Hopper-v5").__name__
        'hopper_termination'
        >>> resolve_termination("torchrl_demorl.models.termination.no_termination").__name__
        'no_termination'
    """
    from torchrl_demorl.models.termination import _REGISTRY, known_termination_ids

    if spec == "none":
        return None
    if spec in _REGISTRY:
        return _REGISTRY[spec]
    if "." in spec and "-" not in spec:
        module, _, name = spec.rpartition(".")
        try:
            fn = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"cannot import {spec!r} ({err})") from err
        if not callable(fn):
            raise ValueError(f"{spec!r} is not callable")
        return fn
    raise ValueError(
        "allowed: an env id with a known termination rule ("
        + ", ".join(known_termination_ids())
        + "), none (the model never predicts termination), or a dotted path "
        "package.module.function to (observation, action, next_observation) -> bool [..., 1]; "
        "set it as termination: in the task's yaml (recipes/config/task/<name>.yaml) or "
        "task.termination=... on the command line"
    )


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
        out = {}
        for key, value in node.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix.rstrip("."): node}
