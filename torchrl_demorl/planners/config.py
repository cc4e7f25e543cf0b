"""One config for the DMD-MPC planner: plain values in, the planner and its objects out.

:class:`DMDMPCPlannerConfig` is the planner block of a preset
(``recipes/config/preset/demorl.yaml``'s ``planner:``) as a dataclass, the
way TorchRL's ``TdMpc2PlannerConfig`` describes its planner; it imports no
Hydra, so a recipe, a benchmark or a notebook builds the same planner from
the same values (:meth:`DMDMPCPlannerConfig.from_config` takes a dict or an
OmegaConf ``DictConfig`` and refuses unknown keys).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch

from torchrl_demorl.planners.budget import (
    DMDIterations,
    EliteCarryOver,
    MeanChangeStop,
    PopulationDecay,
)
from torchrl_demorl.planners.dmd_mpc import DMDMPCPlanner
from torchrl_demorl.planners.proposals import ColoredNoiseProposal, GaussianProposal
from torchrl_demorl.planners.shifts import (
    DMDShift,
    FeedbackShift,
    PolicyShift,
    PreviousMeanShift,
    ZeroShift,
)
from torchrl_demorl.planners.steppers import _SCORINGS, EnsembleStepper, EnvStepper, ModelStepper
from torchrl_demorl.planners.tail import PolicyTail
from torchrl_demorl.planners.utilities import CEMEliteUtility, DMDUtility, MPPIUtility
from torchrl_demorl.validation import check_bool, check_choice, check_int, check_range

__all__ = ["DMDMPCPlannerConfig"]


@dataclass
class DMDMPCPlannerConfig:
    """The DMD-MPC planner's settings as plain values (a preset's ``planner`` block).

    Attributes:
        alpha: DMD step size in ``[0, 1]``.
        num_candidates: sampled sequences per start state.
        optim_steps: DMD iterations per round (an upper bound with ``early_stop_tolerance``).
        gamma: discount (the recipes pass SAC's).
        utility: ``"cem"`` (:class:`CEMEliteUtility`) or ``"mppi"`` (:class:`MPPIUtility`).
        elite_fraction: CEM's elite fraction (``utility="cem"``).
        weighting: CEM's elite weighting, ``"return"`` or ``"uniform"``.
        temperature: MPPI's temperature (``utility="mppi"``).
        shift: ``"policy"``, ``"previous"`` or ``"zero"``.
        sample_shift: the policy shift samples the policy (``PolicyShift(sample=True)``).
        policy_candidates: extra candidates following the policy (``PolicyShift``).
        previous_fill: ``PreviousMeanShift(fill=...)``, ``"repeat"`` or ``"zero"``.
        execution: ``"open_loop"`` or ``"feedback"`` (:class:`FeedbackShift`, with
            ``shift="policy"`` and ``sample_shift=False``).
        action_std: the proposal's std (``None``: a quarter of the action range).
        std_source: ``"fixed"`` or ``"policy"``.
        covariance_step: the proposal's covariance step in ``[0, 1]``.
        noise_beta: colored-noise exponent of the proposal (:class:`ColoredNoiseProposal`);
            ``0``: white noise (:class:`GaussianProposal`).
        population_decay: :class:`PopulationDecay`'s rate ``>= 1`` (``1``: none).
        elite_carry_fraction: :class:`EliteCarryOver`'s fraction of elites kept (``0``: none).
        elite_carry_across_rounds: the kept elites also go to the next round.
        early_stop_tolerance: :class:`MeanChangeStop`'s tolerance (``None``: no early stop).
        scoring: candidate scoring of the :class:`EnsembleStepper` (``"mean"``,
            ``"sample"``, ``"elite_mean"``; ``None``: the env's default stepper).
        max_batch_elements: the stepper's cap on start states x candidates per pass.
        never_worse: keep the policy's rollout where the plan scores lower.
        policy_tail_steps: :class:`PolicyTail`'s ``K``, policy steps on the model after
            the planned ones before the value is read (``0``: none, the paper's score).
        terminal_value: :meth:`make` passes the value module (``False``: none).
        terminal_value_critic: which critics :meth:`make_value` reads, ``"online"``
            (SAC's current critics, the paper's) or ``"target"`` (the polyak-averaged ones:
            the plans are not selected on the online critic's latest errors; issue 18).
        terminal_value_samples: actions sampled per state in :meth:`make_value`'s soft value.
        max_start_states: cap on start states per round (read by the inner loop, not here).

    Examples:
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> cfg = DMDMPCPlannerConfig.from_config({"alpha": 1.0, "shift": "previous",
        ...     "num_candidates": 32, "optim_steps": 2})
        >>> planner = cfg.make(PendulumDynamicsEnv(), horizon=5)
        >>> planner.shift, planner.num_candidates
        (PreviousMeanShift(fill='repeat'), 32)
        >>> DMDMPCPlannerConfig.from_config({"alpha": 1.0, "horizn": 5})
        Traceback (most recent call last):
        ...
        ValueError: unknown planner setting 'horizn'; valid settings: action_std, alpha, ...
    """

    alpha: float = 1.0
    num_candidates: int = 100
    optim_steps: int = 1
    gamma: float = 0.99
    utility: str = "cem"
    elite_fraction: float = 0.1
    weighting: str = "return"
    temperature: float = 1.0
    shift: str = "policy"
    sample_shift: bool = False
    policy_candidates: int = 0
    previous_fill: str = "repeat"
    execution: str = "open_loop"
    action_std: float | None = None
    std_source: str = "fixed"
    covariance_step: float = 0.0
    noise_beta: float = 0.0
    population_decay: float = 1.0
    elite_carry_fraction: float = 0.0
    elite_carry_across_rounds: bool = True
    early_stop_tolerance: float | None = None
    scoring: str | None = None
    max_batch_elements: int | None = None
    never_worse: bool = True
    policy_tail_steps: int = 0
    terminal_value: bool = True
    terminal_value_critic: str = "online"
    terminal_value_samples: int = 1
    max_start_states: int | None = None

    def __post_init__(self) -> None:
        """One validation block: every setting, even one the other settings leave unused
        (``temperature`` with ``utility="cem"``, ``previous_fill`` with the policy shift),
        so that a wrong value is never silently ignored."""
        for field in dataclasses.fields(self):
            _check_setting(field.name, getattr(self, field.name))
        self._checked = True

    def __setattr__(self, name: str, value) -> None:
        # a setting changed after construction goes through the same check, so the
        # ``make_*`` methods below can trust every value (one check, in one place)
        if getattr(self, "_checked", False) and name in _SETTING_CHECKS:
            _check_setting(name, value)
        object.__setattr__(self, name, value)

    @classmethod
    def from_config(cls, config: Mapping, **overrides) -> DMDMPCPlannerConfig:
        """From a dict or ``DictConfig`` (a preset's planner block), plus ``overrides``.

        Unknown keys raise one ``ValueError`` listing them and the valid ones.
        """
        if hasattr(config, "_metadata"):  # an OmegaConf DictConfig, without importing it
            from omegaconf import OmegaConf

            config = OmegaConf.to_container(config, resolve=True)
        if not isinstance(config, Mapping):
            raise TypeError(
                "from_config takes a mapping of planner settings (a dict or a DictConfig), got "
                f"{type(config).__name__}"
            )
        values = {**dict(config), **overrides}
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
        """:class:`CEMEliteUtility` or :class:`MPPIUtility` from ``utility`` and its knobs."""
        if self.utility == "cem":
            return CEMEliteUtility(elite_fraction=self.elite_fraction, weighting=self.weighting)
        return MPPIUtility(temperature=self.temperature)

    def make_shift(self) -> DMDShift:
        """The shift object from ``shift``, ``execution`` and the shift knobs."""
        if self.execution == "feedback":
            if self.shift != "policy" or self.sample_shift or self.policy_candidates:
                raise ValueError(
                    "execution='feedback' plans offsets around the policy's mean: it needs "
                    "shift='policy', sample_shift=False and policy_candidates=0"
                )
            return FeedbackShift()
        if self.shift == "policy":
            return PolicyShift(sample=self.sample_shift, policy_candidates=self.policy_candidates)
        if self.shift == "previous":
            return PreviousMeanShift(fill=self.previous_fill)
        return ZeroShift()

    def make_proposal(self, generator: torch.Generator | None = None) -> GaussianProposal:
        """:class:`GaussianProposal` (or :class:`ColoredNoiseProposal` with ``noise_beta > 0``)
        drawing from ``generator``."""
        kwargs = dict(
            action_std=self.action_std,
            std_source=self.std_source,
            covariance_step=self.covariance_step,
            generator=generator,
        )
        if self.noise_beta == 0:
            return GaussianProposal(**kwargs)
        return ColoredNoiseProposal(beta=self.noise_beta, **kwargs)

    def make_population(self) -> PopulationDecay | None:
        """:class:`PopulationDecay` of ``population_decay``, ``None`` at ``1``."""
        rate = self.population_decay
        return None if rate == 1 else PopulationDecay(rate=rate)

    def make_elite_carry(self) -> EliteCarryOver | None:
        """:class:`EliteCarryOver` of ``elite_carry_fraction``, ``None`` at ``0``."""
        if self.elite_carry_fraction == 0:
            return None
        return EliteCarryOver(
            fraction=self.elite_carry_fraction, across_rounds=self.elite_carry_across_rounds
        )

    def make_early_stop(self) -> MeanChangeStop | None:
        """:class:`MeanChangeStop` of ``early_stop_tolerance``, ``None`` without one."""
        tolerance = self.early_stop_tolerance
        return None if tolerance is None else MeanChangeStop(tolerance=tolerance)

    def make_iterations(self) -> DMDIterations:
        """The iteration budget: ``optim_steps`` and the three cost-aware options above.

        Examples:
            >>> DMDMPCPlannerConfig(optim_steps=3, early_stop_tolerance=0.1).make_iterations()
            DMDIterations(steps=3, population=None, elite_carry=None, early_stop=MeanChangeStop(tolerance=0.1))
        """
        return DMDIterations(
            steps=self.optim_steps,
            population=self.make_population(),
            elite_carry=self.make_elite_carry(),
            early_stop=self.make_early_stop(),
        )

    def make_tail(self) -> PolicyTail | None:
        """:class:`PolicyTail` of ``policy_tail_steps``, ``None`` at ``0``.

        Examples:
            >>> DMDMPCPlannerConfig(policy_tail_steps=10).make_tail()
            PolicyTail(steps=10, sample=False)
            >>> DMDMPCPlannerConfig(policy_tail_steps=-1).make_tail()
            Traceback (most recent call last):
            ...
            ValueError: policy_tail_steps must be an integer >= 0; got -1
        """
        steps = self.policy_tail_steps
        return None if steps == 0 else PolicyTail(steps=steps)

    def make_value(self, loss):
        """The terminal value ``V(x_H)`` of a TorchRL ``SACLoss``: :class:`SoftStateValue` on
        ``terminal_value_critic``'s critics with ``terminal_value_samples`` actions per state.

        Examples:
            >>> from torchrl.data import Bounded
            >>> from torchrl_demorl.objectives import make_sac_loss, make_sac_modules
            >>> actor, qvalue = make_sac_modules(3, Bounded(-2.0, 2.0, shape=(1,)), hidden_sizes=(8,))
            >>> loss, _ = make_sac_loss(actor, qvalue)
            >>> cfg = DMDMPCPlannerConfig(terminal_value_critic="target", terminal_value_samples=4)
            >>> cfg.make_value(loss).num_samples
            4
            >>> DMDMPCPlannerConfig(terminal_value_critic="polyak").make_value(loss)
            Traceback (most recent call last):
            ...
            ValueError: unknown terminal_value_critic 'polyak'; valid choices: 'online', 'target'
        """
        from torchrl_demorl.objectives import SoftStateValue

        return SoftStateValue.from_sac_loss(
            loss,
            target=self.terminal_value_critic == "target",
            num_samples=self.terminal_value_samples,
        )

    def make_stepper(self, env) -> ModelStepper:
        """The stepper of ``env``: :class:`EnsembleStepper` (``scoring``) where it has ``step_tensors``."""
        cap = self.max_batch_elements
        tensors = callable(getattr(env, "step_tensors", None))
        if self.scoring is None:
            return (EnsembleStepper if tensors else EnvStepper)(env, max_batch_elements=cap)
        if not tensors and self.scoring == "sample":  # env.step: the model's own sampling
            return EnvStepper(env, max_batch_elements=cap)
        return EnsembleStepper(env, scoring=self.scoring, max_batch_elements=cap)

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
        """The :class:`DMDMPCPlanner` on ``env`` with ``policy`` and (``terminal_value``) ``value``."""
        return DMDMPCPlanner(
            env=env,
            horizon=horizon,
            alpha=self.alpha,
            policy=policy,
            value=value if self.terminal_value else None,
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


def _positive_or_none(name: str, value) -> None:
    if value is not None:
        check_range(name, value, 0.0, math.inf, open_low=True, open_high=True)


def _int_or_none(name: str, value) -> None:
    if value is not None:
        check_int(name, value, 1)


def _choice(*choices):
    return lambda name, value: check_choice(name, value, choices)


def _int_from(minimum: int):
    return lambda name, value: check_int(name, value, minimum)


def _range(low: float, high: float, **open_ends):
    return lambda name, value: check_range(name, value, low, high, **open_ends)


# Each setting's check, the one place its valid values are written: bools are refused where
# a number is meant (``True == 1`` would silently mean "no decay"), and every setting is
# checked, even one the others leave unused.
_SETTING_CHECKS = {
    "alpha": _range(0.0, 1.0),
    "num_candidates": _int_from(0),
    "optim_steps": _int_from(1),
    "gamma": _range(0.0, 1.0, open_low=True),
    "utility": _choice("cem", "mppi"),
    "elite_fraction": _range(0.0, 1.0, open_low=True),
    "weighting": _choice("return", "uniform"),
    "temperature": _range(0.0, math.inf, open_low=True, open_high=True),
    "shift": _choice("policy", "previous", "zero"),
    "sample_shift": check_bool,
    "policy_candidates": _int_from(0),
    "previous_fill": _choice("repeat", "zero"),
    "execution": _choice("open_loop", "feedback"),
    # a number, a list or a tensor: the proposal's own check, so it is written once
    "action_std": lambda name, value: value is None or GaussianProposal(action_std=value),
    "std_source": _choice("fixed", "policy"),
    "covariance_step": _range(0.0, 1.0),
    "noise_beta": _range(0.0, ColoredNoiseProposal.MAX_BETA),
    "population_decay": _range(1.0, math.inf),
    "elite_carry_fraction": _range(0.0, 1.0),
    "elite_carry_across_rounds": check_bool,
    "early_stop_tolerance": _positive_or_none,
    "scoring": lambda name, value: None if value is None else check_choice(name, value, _SCORINGS),
    "max_batch_elements": _int_or_none,
    "never_worse": check_bool,
    "policy_tail_steps": _int_from(0),
    "terminal_value": check_bool,
    "terminal_value_critic": _choice("online", "target"),
    "terminal_value_samples": _int_from(1),
    "max_start_states": _int_or_none,
}


def _check_setting(name: str, value) -> None:
    _SETTING_CHECKS[name](name, value)
