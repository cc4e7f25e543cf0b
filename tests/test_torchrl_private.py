"""The private TorchRL / torch helpers the library uses still exist and behave as relied on.

If one of these fails after a TorchRL or torch upgrade, update
``torchrl_demorl/_torchrl_private.py`` (the one place that imports them).
"""

from __future__ import annotations

import torch

from torchrl_demorl._torchrl_private import planning_done_keys, safetanh_noeps, standard_normal
from torchrl_demorl.envs.analytic import PendulumDynamicsEnv


def test_planning_done_keys_are_the_next_done_keys():
    assert planning_done_keys(PendulumDynamicsEnv()) == [("next", "done")]


def test_safetanh_noeps_is_a_tanh_kept_inside_the_open_interval():
    x = torch.tensor([-100.0, -1.0, 0.0, 0.5, 100.0])
    y = safetanh_noeps(x)
    torch.testing.assert_close(y[1:4], torch.tanh(x[1:4]))
    assert (y.abs() < 1).all()  # tanh(+-100) is exactly +-1 in float32; the safe one is not


def test_standard_normal_draws_from_the_global_stream():
    torch.manual_seed(0)
    a = standard_normal((3, 2), dtype=torch.float32, device=torch.device("cpu"))
    torch.manual_seed(0)
    assert a.shape == (3, 2) and torch.equal(a, torch.randn(3, 2))
