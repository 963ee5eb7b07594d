"""The compiled reward path of the models without a two-link kernel (planar10, ur5):
:func:`sync_env.kernels.any_model_reward_loop` gives the numpy reward's bits."""

from __future__ import annotations

import numpy as np
import pytest

from sync_env import SyncCore, kernels, make_scenario


def _presets() -> list[str]:
    presets = ["planar10"]
    try:
        import pinocchio  # noqa: F401
    except ImportError:
        return presets
    return [*presets, "ur5"]


@pytest.mark.needs_jit
@pytest.mark.parametrize("preset", _presets())
def test_any_model_reward_kernel_equals_the_numpy_reward(preset: str) -> None:
    core = SyncCore(make_scenario(preset), num_envs=3, backend="numpy")
    core.reset(seed=1)
    k = kernels.load()
    assert k is not None
    K = core.nbr_index.shape[1]
    rewards = k.any_model_rewards(core.n, K)
    rng = np.random.default_rng(0)
    limit = np.asarray(core.torque_limit if core.torque_limit is not None else 10.0)
    spec = core.scenario.reward
    scale = 1.0 / (spec.tracking + spec.sync + spec.effort)
    constants = (spec.tracking * scale, spec.sync * scale, spec.effort * scale, spec.error_floor,
                 spec.log_norm, *core.effort_normaliser)  # fmt: skip
    for _ in range(5):
        q_applied = core.q.copy()
        res = core.step(rng.uniform(-limit, limit, (3, core.m, core.n)))
        load = core.model.gravity(q_applied, core.plant_params)
        q0 = core.leader()[0]
        out = np.empty((3, 3, core.m))
        rewards(core.q, q0, res.torque, load, core.nbr_index, core.nbr_weight[None], *constants, out)
        for c, name in enumerate(("tracking", "sync", "effort")):
            np.testing.assert_array_equal(out[c], res.reward_terms[name], err_msg=name)
