"""Register the robot tasks with gymnasium and their termination functions with the library."""

from __future__ import annotations

import gymnasium as gym

__all__ = [
    "LEG2R_ID",
    "LEG2R_V1_ID",
    "LEG2R_V1_KWARGS",
    "LINK_SERVER_TASKS",
    "LEG2R_LINK_ID",
    "LEG2R_LINK_V1_ID",
    "LEG2R_LINK_V1_KWARGS",
    "QUADRUPED_TG_ID",
    "register_envs",
]

#: gymnasium id of :class:`~torchrl_demorl.robots.leg2r.Leg2REnv` as first built: 500 Hz
#: policy, 3 N·m actions, rewards in cm (no learner tracked with it: issue 32).
LEG2R_ID = "torchrl_demorl/Leg2R-v0"
#: gymnasium id of the frozen learnable 2R leg task (issue 32; ``LEG2R_V1_KWARGS``).
LEG2R_V1_ID = "torchrl_demorl/Leg2R-v1"
#: Leg2R-v1's keyword arguments, chosen by ``benchmarks/leg2r_design.py``'s rule on its
#: diagnostic seeds and frozen (each choice and its reason: :class:`Leg2REnv`'s docstring).
LEG2R_V1_KWARGS = {
    "control_substeps": 5,
    "max_torque": 1.0,
    "tracking_features": True,
    "position_scale": 100.0 / 3.0,  # the reward's unit: 3 cm (and 0.3 m/s)
    "velocity_scale": 10.0 / 3.0,
}
#: gymnasium id of :class:`~torchrl_demorl.robots.quadruped.QuadrupedTGEnv`.
QUADRUPED_TG_ID = "torchrl_demorl/QuadrupedTG-v0"
#: gymnasium id of the 2R leg behind the UDP robot link
#: (:func:`~torchrl_demorl.robots.link.client.make_leg2r_link_env`).
LEG2R_LINK_ID = "torchrl_demorl/Leg2RLink-v0"
#: gymnasium id of Leg2R-v1 behind the robot link (``recipes/hil.py task=leg2r_link``): the
#: reference server runs ``LEG2R_V1_KWARGS`` (``server.link_task_kwargs("v1")``: the 500 Hz
#: torque loop, a state every 5 ticks); the client's observation is v1's 18 entries. A new
#: id, not a change of ``-v0``: a run's config names the task it learned, and ``-v0`` still
#: serves a robot whose policy runs at the torque loop's rate.
LEG2R_LINK_V1_ID = "torchrl_demorl/Leg2RLink-v1"
#: The reference robot server's task (``link.server.LINK_TASKS``: its model and budgets)
#: behind each link id, for ``recipes/hil.py``'s spawned server.
LINK_SERVER_TASKS = {LEG2R_LINK_ID: "v0", LEG2R_LINK_V1_ID: "v1"}
#: Leg2RLink-v1's client keyword arguments (:func:`~torchrl_demorl.robots.link.client.
#: make_leg2r_link_env`): v1's observation and reward unit; the staleness bound and the
#: resend period at 2 policy periods (20 ms) of its 100 Hz policy.
LEG2R_LINK_V1_KWARGS = {
    "tracking_features": True,
    "position_scale": LEG2R_V1_KWARGS["position_scale"],
    "velocity_scale": LEG2R_V1_KWARGS["velocity_scale"],
    "max_age": 0.02,
    "resend_every": 0.02,
}

# id -> (entry point, max_episode_steps, termination function "module:name"[, kwargs]).
# 1000 steps per episode, as in the paper's hardware runs (1000 interactions per
# epoch / episode): 2 s of the 500 Hz leg, 20 s of the 50 Hz quadruped.
_SPECS = {
    LEG2R_ID: (
        "torchrl_demorl.robots.leg2r:Leg2REnv",
        1000,
        "torchrl_demorl.robots.leg2r:leg2r_termination",
    ),
    LEG2R_V1_ID: (
        "torchrl_demorl.robots.leg2r:Leg2REnv",
        1000,  # 10 s at 100 Hz
        "torchrl_demorl.robots.leg2r:Leg2RTermination",
        LEG2R_V1_KWARGS,
    ),
    QUADRUPED_TG_ID: (
        "torchrl_demorl.robots.quadruped:QuadrupedTGEnv",
        1000,
        "torchrl_demorl.robots.quadruped:quadruped_termination",
    ),
    LEG2R_LINK_ID: (
        "torchrl_demorl.robots.link.client:make_leg2r_link_env",
        1000,
        "torchrl_demorl.robots.leg2r:leg2r_termination",
    ),
    LEG2R_LINK_V1_ID: (
        "torchrl_demorl.robots.link.client:make_leg2r_link_env",
        1000,  # 10 s at 100 Hz, as Leg2R-v1
        "torchrl_demorl.robots.leg2r:Leg2RTermination",
        LEG2R_LINK_V1_KWARGS,
    ),
}


def _load(path: str):
    import importlib

    module, name = path.split(":")
    return getattr(importlib.import_module(module), name)


def register_envs() -> list[str]:
    """Register the robot tasks: ``torchrl_demorl/Leg2R-v0``, ``-v1``, ``QuadrupedTG-v0``,
    ``Leg2RLink-v0``, ``Leg2RLink-v1``.

    Importing :mod:`torchrl_demorl.robots` calls this; nothing else in the library
    does, so the model env and the planner stay free of MuJoCo and PyBullet.
    Idempotent: ids already in gymnasium's registry are left as they are, and the
    termination functions are (re-)registered with ``overwrite=True`` in
    :mod:`torchrl_demorl.models.termination` under the same ids, so world models
    can find them with ``get_termination_fn(env_id)``. Constructor kwargs passed to
    ``gymnasium.make`` override the defaults; note the registered quadruped
    termination function assumes the default fall thresholds.

    Returns:
        The registered ids.

    Examples:
        >>> import gymnasium as gym
        >>> register_envs()  # doctest: +NORMALIZE_WHITESPACE
        ['torchrl_demorl/Leg2R-v0', 'torchrl_demorl/Leg2R-v1', 'torchrl_demorl/QuadrupedTG-v0',
         'torchrl_demorl/Leg2RLink-v0', 'torchrl_demorl/Leg2RLink-v1']
        >>> register_envs() == register_envs()  # idempotent
        True
        >>> env = gym.make("torchrl_demorl/Leg2R-v0", period=1.0)
        >>> env.spec.max_episode_steps
        1000
        >>> env.close()
        >>> from torchrl_demorl.models.termination import get_termination_fn
        >>> get_termination_fn("torchrl_demorl/Leg2R-v0").__name__
        'leg2r_termination'
    """
    # Imported here: torchrl_demorl.models pulls in torch/torchrl modules that
    # gymnasium-only users of the envs do not need at import time.
    from torchrl_demorl.models.termination import register_termination_fn

    for env_id, (entry_point, max_steps, termination, *kwargs) in _SPECS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point=entry_point,
                max_episode_steps=max_steps,
                kwargs=dict(kwargs[0]) if kwargs else {},
            )
        fn = _load(termination)
        if kwargs and hasattr(fn, "from_env_kwargs"):  # a rule that depends on the kwargs
            fn = fn.from_env_kwargs(kwargs[0])
        register_termination_fn(env_id, fn, overwrite=True)
    return list(_SPECS)
