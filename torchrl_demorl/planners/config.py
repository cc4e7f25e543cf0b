"""One config for the DMD-MPC planner: plain values in, the planner and its objects out.

:class:`DMDMPCPlannerConfig` is the planner block of a preset
(``recipes/config/preset/demorl.yaml``'s ``planner:``) as a dataclass, the way
TorchRL's ``TdMpc2PlannerConfig`` describes its planner: its fields are the
constructor's parameters, and each section (``utility``, ``shift``, ``proposal``,
``stepper``, ``iterations``, ``tail``, ``value``) holds the keyword arguments of
the one object :meth:`DMDMPCPlannerConfig.make` builds from it, with ``name``
choosing the class where there are several. Nothing is checked twice: a
section is valid where its object can be built (each object checks its own
knobs), so every bound is written once, in the object. It imports no Hydra, so
a recipe (``recipes/schema.py`` validates the block with it), a benchmark or a
notebook builds the same planner from the same values
(:meth:`DMDMPCPlannerConfig.from_config` takes a dict or an OmegaConf
``DictConfig`` and refuses unknown keys). 0.2's flat keys (``optim_steps``,
``noise_beta``, ...) are still read, with a ``DeprecationWarning`` naming each
new key (:data:`~torchrl_demorl.planners._legacy.FLAT_PLANNER_KEYS`).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field

import torch

from torchrl_demorl.planners.budget import (
    DMDIterations,
    EliteCarryOver,
    MeanChangeStop,
    PopulationDecay,
)
from torchrl_demorl.planners.dmd_mpc import DMDMPCPlanner, check_planner_settings
from torchrl_demorl.planners.proposals import ColoredNoiseProposal, GaussianProposal
from torchrl_demorl.planners.shifts import (
    DMDShift,
    FeedbackShift,
    PolicyShift,
    PreviousMeanShift,
    ZeroShift,
)
from torchrl_demorl.planners.steppers import (
    EnsembleStepper,
    EnvStepper,
    ModelStepper,
    check_stepper_settings,
)
from torchrl_demorl.planners.tail import PolicyTail
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility, MPPIUtility
from torchrl_demorl.validation import check_bool, check_choice, check_int

__all__ = ["DMDMPCPlannerConfig"]

#: section -> ``name`` -> the class its other keys are the keyword arguments of
_CLASSES = {
    "utility": {"cem": CEMEliteUtility, "mppi": MPPIUtility},
    "shift": {
        "policy": PolicyShift,
        "feedback": FeedbackShift,
        "previous": PreviousMeanShift,
        "zero": ZeroShift,
    },
    "proposal": {"gaussian": GaussianProposal, "colored_noise": ColoredNoiseProposal},
}
#: the keyword arguments a section may hold where its object is built from more than them
_SECTION_KEYS = {
    "stepper": ("scoring", "max_batch_elements"),
    "iterations": ("steps", "population", "elite_carry", "early_stop"),
    "tail": ("steps", "sample"),
    "value": ("target", "num_samples"),
}
#: the objects of ``iterations``' sub-sections
_ITERATION_PARTS = {
    "population": PopulationDecay,
    "elite_carry": EliteCarryOver,
    "early_stop": MeanChangeStop,
}
# a section's keys set to null are left to the object's default (so that a preset deriving from
# another can unset the knobs of the class it replaces: mopac's ``elite_fraction: null``)
_UNSET = None


def _given(section: Mapping) -> dict:
    return {k: v for k, v in section.items() if v is not _UNSET}


def _accepted(cls) -> list[str]:
    """The keyword-only arguments of ``cls`` (through the ``**kwargs`` of subclasses)."""
    keys = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        keys |= {p.name for p in params if p.kind is p.KEYWORD_ONLY}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    return sorted(keys - {"generator"})  # the generator is :meth:`make`'s argument


def _build(path: str, cls, kwargs: dict, **given):
    """``cls(**kwargs, **given)``; a bad key or value is one ``ValueError`` naming ``path``."""
    accepted = _accepted(cls)
    unknown = sorted(set(kwargs) - set(accepted))
    if unknown:
        names = ", ".join(f"{path}.{k}" for k in unknown)
        raise ValueError(
            f"unknown planner setting{'s' if len(unknown) > 1 else ''} {names} for "
            f"{cls.__name__}; valid settings of {path}: {', '.join(accepted) or 'none'}"
        )
    try:
        return cls(**kwargs, **given)
    except (TypeError, ValueError) as err:
        raise ValueError(f"planner setting {path}: {err}") from None


def _section(path: str, value, *, nullable: bool = False) -> dict | None:
    if value is None and nullable:
        return None
    if not isinstance(value, Mapping):
        allowed = "a mapping" + (" or null" if nullable else "")
        raise ValueError(f"planner setting {path} must be {allowed}; got {value!r}")
    return dict(value)


def _named(path: str, section: Mapping) -> tuple[type, dict]:
    """The class ``section["name"]`` names among :data:`_CLASSES` and its keyword arguments."""
    section = _section(path, section)
    classes = _CLASSES[path]
    name = section.pop("name", None)
    check_choice(f"{path}.name", name, classes)
    return classes[name], _given(section)


def _keys(path: str, section: dict) -> dict:
    unknown = sorted(set(section) - set(_SECTION_KEYS[path]))
    if unknown:
        raise ValueError(
            f"unknown planner setting {path}.{unknown[0]}; valid settings of {path}: "
            f"{', '.join(_SECTION_KEYS[path])}"
        )
    return _given(section)


@dataclass
class DMDMPCPlannerConfig:
    """The DMD-MPC planner's settings as plain values (a preset's ``planner`` block).

    The fields are :class:`DMDMPCPlanner`'s parameters (but ``env``, ``horizon``,
    ``policy`` and ``device``, given to :meth:`make`), each section the keyword
    arguments of one object:

    Attributes:
        alpha: DMD step size in ``[0, 1]``.
        num_candidates: sampled sequences per start state, ``>= 0`` (``0`` where the shift's
            ``policy_candidates`` are the only ones).
        utility: ``{name: cem, elite_fraction, weighting}`` (:class:`CEMEliteUtility`) or
            ``{name: mppi, temperature}`` (:class:`MPPIUtility`).
        shift: ``{name: policy, sample, policy_candidates}`` (:class:`PolicyShift`),
            ``{name: feedback}`` (:class:`FeedbackShift`), ``{name: previous, fill}``
            (:class:`PreviousMeanShift`) or ``{name: zero}`` (:class:`ZeroShift`).
        proposal: ``{name: gaussian, action_std, std_source, covariance_step}``
            (:class:`GaussianProposal`) or ``{name: colored_noise, beta, ...}``
            (:class:`ColoredNoiseProposal`); :meth:`make` gives it the ``generator``.
        stepper: ``{scoring, max_batch_elements}``: the :class:`EnsembleStepper`'s (``scoring``
            null: the env's default stepper, :func:`~.steppers.make_stepper`).
        iterations: ``{steps, population, elite_carry, early_stop}``
            (:class:`DMDIterations`), each option null (off) or the keyword arguments of
            its object: ``population: {rate}`` (:class:`PopulationDecay`),
            ``elite_carry: {fraction, across_rounds}`` (:class:`EliteCarryOver`),
            ``early_stop: {tolerance}`` (:class:`MeanChangeStop`).
        tail: null (the value at ``x_H``, the paper's score) or ``{steps, sample}``
            (:class:`PolicyTail`).
        gamma: discount in ``(0, 1]`` (the recipes pass SAC's).
        never_worse: keep the policy's rollout where the plan scores lower.
        value: null (no terminal value) or ``{target, num_samples}``: :meth:`make_value`'s
            :meth:`SoftStateValue.from_sac_loss <torchrl_demorl.objectives.SoftStateValue.from_sac_loss>`
            (``target``: the polyak-averaged critics, issue 18; ``num_samples`` actions per state).
        max_start_states: cap on start states per round, ``>= 1`` or null: not the planner's, read
            by the inner loop's collector (``recipes/utils.py``).

    A section's key set to null is left to its object's default (``action_std: null``: a
    quarter of the action range).

    Examples:
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> cfg = DMDMPCPlannerConfig.from_config({"alpha": 1.0, "shift": {"name": "previous"},
        ...     "num_candidates": 32, "iterations": {"steps": 2}})
        >>> planner = cfg.make(PendulumDynamicsEnv(), horizon=5)
        >>> planner.shift, planner.num_candidates, planner.iterations.steps
        (PreviousMeanShift(fill='repeat'), 32, 2)
        >>> DMDMPCPlannerConfig.from_config({"alpha": 1.0, "horizn": 5})
        Traceback (most recent call last):
        ...
        ValueError: unknown planner setting 'horizn'; valid settings: alpha, gamma, ...
        >>> DMDMPCPlannerConfig(proposal={"name": "gaussian", "covariance_step": 2.0})
        Traceback (most recent call last):
        ...
        ValueError: planner setting proposal: covariance_step must lie in [0.0, 1.0]; got 2.0
    """

    alpha: float = 1.0
    num_candidates: int = 100
    utility: dict = field(
        default_factory=lambda: {"name": "cem", "elite_fraction": 0.1, "weighting": "return"}
    )
    shift: dict = field(default_factory=lambda: {"name": "policy"})
    proposal: dict = field(default_factory=lambda: {"name": "gaussian"})
    stepper: dict = field(default_factory=lambda: {"scoring": None, "max_batch_elements": None})
    iterations: dict = field(default_factory=lambda: {"steps": 1})
    tail: dict | None = None
    gamma: float = 0.99
    never_worse: bool = True
    value: dict | None = field(default_factory=lambda: {"target": False, "num_samples": 1})
    max_start_states: int | None = None

    def __post_init__(self) -> None:
        """Every setting checked once, by building the object that reads it (the env's stepper
        and the value's critics excepted: their settings by those objects' own checks)."""
        check_planner_settings(
            alpha=self.alpha,
            num_candidates=self.num_candidates,
            gamma=self.gamma,
            never_worse=self.never_worse,
            policy_candidates=self.make_shift().policy_candidates,
        )
        self.make_utility(), self.make_proposal(), self.make_iterations(), self.make_tail()
        stepper = _keys("stepper", _section("stepper", self.stepper))
        try:
            check_stepper_settings(**stepper)
        except ValueError as err:
            raise ValueError(f"planner setting stepper: {err}") from None
        self._value_settings()
        if self.max_start_states is not None:
            check_int("max_start_states", self.max_start_states, 1)
        object.__setattr__(self, "_checked", True)

    def __setattr__(self, name: str, value) -> None:
        # a setting changed after construction is checked as at construction (the same check)
        if not getattr(self, "_checked", False):
            return object.__setattr__(self, name, value)
        old = getattr(self, name)
        object.__setattr__(self, name, value)
        try:
            self.__post_init__()
        except (TypeError, ValueError):
            object.__setattr__(self, name, old)
            raise

    @classmethod
    def from_config(cls, config: Mapping, **overrides) -> DMDMPCPlannerConfig:
        """From a dict or ``DictConfig`` (a preset's planner block), plus ``overrides``.

        Unknown keys raise one ``ValueError`` listing them and the valid ones; 0.2's flat keys
        are regrouped with a ``DeprecationWarning`` naming the new ones.
        """
        if hasattr(config, "_metadata"):  # an OmegaConf DictConfig, without importing it
            from omegaconf import OmegaConf

            config = OmegaConf.to_container(config, resolve=True)
        if not isinstance(config, Mapping):
            raise TypeError(
                "from_config takes a mapping of planner settings (a dict or a DictConfig), got "
                f"{type(config).__name__}"
            )
        from torchrl_demorl.planners import _legacy

        values = _legacy.grouped_planner_config({**dict(config), **overrides})
        valid = sorted(f.name for f in dataclasses.fields(cls))
        unknown = sorted(set(values) - set(valid))
        if unknown:
            names = ", ".join(repr(k) for k in unknown)
            raise ValueError(
                f"unknown planner setting{'s' if len(unknown) > 1 else ''} {names}; "
                f"valid settings: {', '.join(valid)}"
            )
        return cls(**values)

    # ------------------------------------------------------------------ the objects
    def make_utility(self) -> DMDUtility:
        """The ``utility`` section's :class:`CEMEliteUtility` or :class:`MPPIUtility`."""
        cls, kwargs = _named("utility", self.utility)
        return _build("utility", cls, kwargs)

    def make_shift(self) -> DMDShift:
        """The ``shift`` section's shift object.

        Examples:
            >>> DMDMPCPlannerConfig(shift={"name": "policy", "sample": True}).make_shift()
            PolicyShift(sample=True, policy_candidates=0)
            >>> DMDMPCPlannerConfig(shift={"name": "feedback", "sample": True})
            Traceback (most recent call last):
            ...
            ValueError: unknown planner setting shift.sample for FeedbackShift; valid settings of shift: none
        """
        cls, kwargs = _named("shift", self.shift)
        return _build("shift", cls, kwargs)

    def make_proposal(self, generator: torch.Generator | None = None) -> GaussianProposal:
        """The ``proposal`` section's proposal, drawing from ``generator``."""
        cls, kwargs = _named("proposal", self.proposal)
        return _build("proposal", cls, kwargs, generator=generator)

    def make_iterations(self) -> DMDIterations:
        """The ``iterations`` section's :class:`DMDIterations`, each option's object built.

        Examples:
            >>> DMDMPCPlannerConfig(iterations={"steps": 3, "early_stop": {"tolerance": 0.1}}
            ...     ).make_iterations()
            DMDIterations(steps=3, population=None, elite_carry=None, early_stop=MeanChangeStop(tolerance=0.1))
        """
        kwargs = _keys("iterations", _section("iterations", self.iterations))
        for name, cls in _ITERATION_PARTS.items():
            part = _section(f"iterations.{name}", kwargs.get(name), nullable=True)
            if part is not None:
                kwargs[name] = _build(f"iterations.{name}", cls, _given(part))
        return _build("iterations", DMDIterations, kwargs)

    def make_tail(self) -> PolicyTail | None:
        """The ``tail`` section's :class:`PolicyTail` (null: none).

        Examples:
            >>> DMDMPCPlannerConfig(tail={"steps": 10}).make_tail()
            PolicyTail(steps=10, sample=False)
            >>> DMDMPCPlannerConfig(tail={"steps": 0}).make_tail()
            Traceback (most recent call last):
            ...
            ValueError: planner setting tail: steps must be an integer >= 1; got 0
        """
        tail = _section("tail", self.tail, nullable=True)
        return None if tail is None else _build("tail", PolicyTail, _keys("tail", tail))

    def _value_settings(self) -> dict | None:
        value = _section("value", self.value, nullable=True)
        if value is None:
            return None
        from torchrl_demorl.objectives.value import check_num_samples

        value = _keys("value", value)
        try:
            check_bool("target", value.get("target", False))
            check_num_samples(value.get("num_samples", 1))
        except ValueError as err:
            raise ValueError(f"planner setting value: {err}") from None
        return value

    def make_value(self, loss):
        """The terminal value ``V(x_H)`` of a TorchRL ``SACLoss``: :class:`SoftStateValue` with the
        ``value`` section's settings (``None`` where it is null).

        Examples:
            >>> from torchrl.data import Bounded
            >>> from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
            >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(8,))
            >>> loss, _ = make_sac_loss(actor, qvalue)
            >>> cfg = DMDMPCPlannerConfig(value={"target": True, "num_samples": 4})
            >>> cfg.make_value(loss).num_samples
            4
            >>> DMDMPCPlannerConfig(value=None).make_value(loss) is None
            True
        """
        from torchrl_demorl.objectives import SoftStateValue

        value = self._value_settings()
        return None if value is None else SoftStateValue.from_sac_loss(loss, **value)

    def make_stepper(self, env) -> ModelStepper:
        """The stepper of ``env``: :class:`EnsembleStepper` (``scoring``) where it has ``step_tensors``."""
        stepper = _keys("stepper", _section("stepper", self.stepper))
        scoring, cap = stepper.get("scoring"), stepper.get("max_batch_elements")
        tensors = callable(getattr(env, "step_tensors", None))
        if scoring is None:
            return (EnsembleStepper if tensors else EnvStepper)(env, max_batch_elements=cap)
        if not tensors and scoring == "sample":  # env.step: the model's own sampling
            return EnvStepper(env, max_batch_elements=cap)
        return EnsembleStepper(env, scoring=scoring, max_batch_elements=cap)

    def make(
        self,
        env,
        policy=None,
        value=None,
        *,
        horizon: int,
        generator: torch.Generator | None = None,
        device: torch.device | str | None = None,
    ) -> DMDMPCPlanner:
        """The :class:`DMDMPCPlanner` on ``env`` with ``policy`` and ``value`` (unless the ``value``
        section is null), each section's object built; ``generator`` goes to the proposal."""
        return DMDMPCPlanner(
            env=env,
            horizon=horizon,
            alpha=self.alpha,
            policy=policy,
            value=value if self.value is not None else None,
            num_candidates=self.num_candidates,
            utility=self.make_utility(),
            shift=self.make_shift(),
            proposal=self.make_proposal(generator),
            stepper=self.make_stepper(env),
            iterations=self.make_iterations(),
            tail=self.make_tail(),
            gamma=self.gamma,
            never_worse=self.never_worse,
            device=device,
        )
