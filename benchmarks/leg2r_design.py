"""Issue 32's Leg2R task design and comparison, fixed before their runs (git log shows when).

``benchmarks/leg2r.py`` runs and reports them; this file holds only what was decided before
any run, so that a reader can check the runs against it.

**Fixed from measurements, not swept** (``python benchmarks/leg2r.py pd`` prints them):

- *Policy rate 100 Hz* (``control_substeps=5``: the 500 Hz torque loop underneath, the torque
  held between policy steps). The joint PD reference on the path's inverse kinematics, its
  gains gridded per rate, tracks with a mean foot error of 0.08 cm at 500 Hz, 0.09 at 250 Hz,
  0.22 at 100 Hz and 0.67 at 50 Hz (10 s, after the first 0.4 s). 100 Hz keeps a 4x margin
  under the 1.0 cm target; SAC's discount 0.99 then spans 1 s (two gait periods) instead of
  0.2 s at 500 Hz, and exploration noise is not averaged away within 2 ms.
- *Torque range 1 N·m per joint* (``max_torque=1.0``; the motors' peak stays 3 N·m). The PD
  reference's 95th-percentile torques at 500 Hz are 0.5 N·m (hip) and 0.12 N·m (knee): at
  3 N·m, uniform random and early SAC actions slam the light leg into its joint limits.
- *Observation*: the v0 entries, plus the tracking error in the reward's units and the gait
  phase (``tracking_features=True``). The error is a difference of observed entries that a
  network would otherwise have to learn to form from inputs 100x smaller than the others.
- *Episode*: 1,000 interactions (10 s at 100 Hz), one epoch each, as the paper's 1,000
  interactions per epoch.
- *Learner*: 2 SAC updates per interaction (the paper's 20 costs ~2 h per 20k-interaction run
  here), target entropy -|A| = -2 (SAC's default).

**Swept on diagnostic seeds**: the reward's unit ``u`` (the paper's form
``0.8 exp(-|p - p_d|^2) + 0.2 exp(-|v - v_d|^2)`` with ``p`` in ``u`` and ``v`` in
``10 u`` per second: ``position_scale = 100 / u``, ``velocity_scale = 10 / u``).
"""

from __future__ import annotations

#: Leg2REnv keyword arguments every candidate shares.
FIXED_ENV_KWARGS = {"control_substeps": 5, "max_torque": 1.0, "tracking_features": True}

#: Candidate reward units (cm): 1 is the v0 task's (a 3 cm error earns e^-9), 3 gives a
#: gradient out to ~6 cm.
REWARD_UNITS_CM = (1.0, 3.0)

DIAGNOSTIC = {
    "preset": "sac",
    "seeds": [100, 101],  # disjoint from the comparison's seeds
    "total_steps": 8000,
    "utd_ratio": 2,
    # the final actor, 10 fixed episodes (reset seeds 20000 + i), mean foot error in cm over
    # every step of every episode
    "eval_episodes": 10,
    "eval_seed": 20_000,
}

#: The rule: the unit with the lower diagnostic foot error (mean over the seeds); within
#: 0.1 cm of each other, the paper's strict 1 cm. Frozen into ``torchrl_demorl/Leg2R-v1``.
TIE_CM = 0.1


def choose_unit(errors_cm: dict[float, float]) -> float:
    """The rule above, on ``{unit: mean diagnostic foot error (cm)}``.

    Examples:
        >>> choose_unit({1.0: 2.5, 3.0: 0.9}), choose_unit({1.0: 0.95, 3.0: 0.9})
        (3.0, 1.0)
    """
    best = min(errors_cm, key=errors_cm.get)
    if errors_cm[best] > errors_cm[min(errors_cm)] - TIE_CM:
        return min(errors_cm)
    return best


def env_kwargs(unit_cm: float) -> dict:
    """Leg2REnv keyword arguments of the candidate with reward unit ``unit_cm``."""
    return {**FIXED_ENV_KWARGS, "position_scale": 100.0 / unit_cm, "velocity_scale": 10.0 / unit_cm}


# --- Stage 2, written at 03:01 UTC while stage 1's unit-3 runs were under way ---------------
# Stage 1's 1 cm runs had not learned at 5,000 interactions (eval return 0.8-2.4 of ~800):
# random actions leave the foot 16 cm (median) from the path and zero torque 10 cm, where a
# 1 or 3 cm kernel has vanished, and a 10 s episode never brings the foot back. The tracking
# field's answer (DeepMimic, Peng et al. 2018): reference state initialisation (each episode
# starts on the path at a random phase) and early termination once tracking is lost, so that
# data gathers where the reward is informative. Stage 2 runs only if stage 1's choice scores
# > TARGET_CM; its candidates end an episode where the reward's position term has vanished
# (3 units: e^-9).
TARGET_CM = 1.0
STAGE2_TERMINATION_UNITS = 3.0


def stage2_env_kwargs(unit_cm: float) -> dict:
    """Stage 2's candidate with reward unit ``unit_cm`` (same units as stage 1)."""
    return {
        **env_kwargs(unit_cm),
        "max_tracking_error": STAGE2_TERMINATION_UNITS * unit_cm / 100.0,
        "initial_phase": "random",
    }


#: What every candidate is scored on: whole 10 s episodes from the path's start, never ended
#: early, so that a candidate cannot score by ending its episodes.
EVAL_ENV_KWARGS = {"max_tracking_error": None, "initial_phase": "start"}


def choose_candidate(errors_cm: dict[str, float]) -> str:
    """Among ``{"s1-u1.0": err, "s1-u3.0": err, "s2-u1.0": err, ...}``: the lowest mean
    diagnostic error; within ``TIE_CM`` of it, stage 1 before stage 2, then the smaller unit.

    Examples:
        >>> choose_candidate({"s1-u1.0": 5.0, "s1-u3.0": 4.0, "s2-u1.0": 0.8, "s2-u3.0": 0.85})
        's2-u1.0'
        >>> choose_candidate({"s1-u1.0": 5.0, "s1-u3.0": 0.9, "s2-u1.0": 0.85})
        's1-u3.0'
    """
    best = min(errors_cm.values())
    close = [k for k, e in errors_cm.items() if e <= best + TIE_CM]
    return min(close, key=lambda k: (k.split("-")[0], float(k.split("-u")[1])))


# --- Stage 1's result and the comparison, written at 03:09 UTC before any comparison run ----
# `python benchmarks/leg2r.py choose`: 1 cm: 12.66 / 13.13 cm (seeds 100 / 101), worse than
# zero torque (10.2 cm); 3 cm: 0.34 / 0.47 cm (returns 959 / 945; PD reference 0.22 cm / 895).
# Stage 1's choice, 3 cm, scores <= TARGET_CM: stage 2 does not run. Frozen as
# torchrl_demorl/Leg2R-v1 (registration.LEG2R_V1_KWARGS == env_kwargs(3.0)).
CHOSEN_UNIT_CM = 3.0


def frozen_env_kwargs() -> dict:
    return env_kwargs(CHOSEN_UNIT_CM)


#: The paper's leg claim (demorl learns faster than sac) on the frozen task, with mbpo beside.
#: Sized to ~90 min of 2 cores (two runs side by side, one thread each): 10,000 interactions
#: (sac tracked by 5,000-7,000 on the diagnostic; the paper's 20,000 would double it), the
#: presets' leg settings (recipes/config/preset_task/*/leg2r.yaml: 2 updates per interaction,
#: model every 500, fits <= 10 epochs, demorl <= 250 start states a round).
COMPARISON = {
    "task": "leg2r",
    "env_id": "torchrl_demorl/Leg2R-v1",
    "presets": ["sac", "demorl", "mbpo"],
    "seeds": [0, 1, 2, 3, 4],
    "total_steps": 10_000,
    "epoch_steps": 1000,  # one evaluation (10 fixed episodes) per epoch
    "max_episode_steps": 1000,
    "overrides": ["task.total_steps=10000"],
    "target_cm": TARGET_CM,  # "tracks": mean foot error <= 1.0 cm on the 10 episodes
    "budgets": [5000, 10_000],  # returns compared at these interactions
    # primary: demorl - sac interactions to the target (the paper's "faster"); then the
    # returns at the budgets and the final foot error; each paired over seeds, bootstrap 95 %
    "differences": [("demorl", "sac"), ("demorl", "mbpo"), ("mbpo", "sac")],
}
#: The reading, fixed now: the paper's claim holds here if demorl - sac interactions to the
#: target has its interval below 0; the issue's target is met if the best preset tracks on 4
#: of 5 seeds at 10,000 interactions.


# --- demorl's repair on the leg, written at 14:10 UTC on 2026-12-25 before any of its runs ----
# The comparison's demorl critics diverged on every seed (TD loss 0.07 at 1,000 interactions,
# ~1e10 at 10,000; the plans' model score with the critic's terminal value 1 -> 1.8e6 as the
# horizon grew 5 -> 15) while its imagined rewards were 0.0004-0.018 a step (real: ~0.9) and
# 95 % of every SAC batch was imagined, each imagined transition drawn 32x against 1.3x for a
# real one. Two loops can feed the critic's own errors back into its targets: SAC bootstraps on
# imagined next states that only the model visits, and the planner keeps the sequences whose
# end the online critic rates highest. The field's answers, each one knob already built:
# a larger real share of every batch (MBPO's 0.05 assumes a model that captures the reward;
# this one's imagined rewards are ~50x too small, so real data must anchor the critic), and
# the planner scoring on the polyak-averaged target critic (TD-M(PC)^2, issue 18's option).
# Two variants, so that the first isolates the real share: demorl's leg settings otherwise.
REPAIR = {
    "preset": "demorl",
    "seeds": DIAGNOSTIC["seeds"],  # the diagnostic seeds, disjoint from the comparison's
    "total_steps": 10_000,  # the comparison's budget
    "variants": {
        "real_half": ["preset.real_ratio=0.5"],
        "real_half_target": ["preset.real_ratio=0.5", "preset.planner.value.target=true"],
    },
}
#: The rule, fixed now: the variant with the lower mean final foot error (10 fixed episodes,
#: the comparison's scoring) over both seeds; it repairs demorl on the leg if it tracks
#: (<= TARGET_CM) on both seeds, and only then does a 5-seed comparison against sac run on it.
#: Reported beside each run's last logged TD loss (``train/loss_qvalue``), to say whether the
#: divergence stopped.


# --- The repair's stage 2, written at 15:02 UTC, stage 1's real_half runs done and its
# real_half_target runs at ~1,000 of 10,000 -----------------------------------------------
# real_half did not stop the divergence: TD loss 0.22 / 0.17 at 2,000 interactions, 2.6e3 /
# 1.4e3 at 7,000, 5.6e6 / 1.3e7 at 9,500 (seeds 100 / 101); eval returns 10-66 of ~970. Its
# final D_MPC (seed 100, 7,500 transitions) against D_ENV, read from the checkpoint: imagined
# states leave the real data's support (joint velocities up to 175 rad/s, real |max| 62; the
# foot 1.26 m below the hip where the leg reaches 0.30; the phase's (sin, cos) of norm 0.80-2.39,
# always 1 for real) and their reward labels reach -0.62, where the real reward is >= 0. Long
# model rollouts (the horizon 5 -> 14 over the run) compound the model's error, and SAC
# bootstraps from those states. Two answers of the field, each built: store only each plan's
# first step (``store_steps=1``: the imagined next state is one model step from a real state,
# as in MBPO's one-step rollouts, while the action is still the plan's), or MOPO's pessimistic
# labels (the elite mean, reward minus label_penalty x the elites' disagreement, lambda 1 as in
# MOPO), which price exactly the states the ensemble has not seen. Each on top of stage 1's
# rule choice; it runs only if that choice does not repair demorl; the same rule and seeds.
REPAIR_STAGE2 = {
    "one_step": ["preset.store_steps=1"],
    "pessimistic": ["preset.labels=pessimistic", "preset.label_penalty=1.0"],
}


# --- The repair's stage 3, written at 16:25 UTC on 2026-12-25 before its runs --------------
# Stage 2's rule choice, real_half+one_step, ended at 1.82 / 1.81 cm with its error still
# falling and its TD loss bounded (0.04-0.11). The paper's leg budget is 20,000 interactions:
# the same two runs resumed from their 10,000-interaction checkpoints to 20,000
# (``task.total_steps`` is a budget key; D_MPC's size and both schedules are those of a
# 20,000-interaction run, since the horizon reaches 15 and the start states their cap of 250
# by epoch 10). The same rule: it repairs demorl if it tracks (<= TARGET_CM) on both seeds at
# 20,000; it is scored beside the 10,000-interaction figures.
REPAIR_STAGE3 = {"variant": "real_half+one_step", "total_steps": 20_000}
