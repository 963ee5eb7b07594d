"""The controllers' fast paths compute what the plain formulas compute.

The laws are written once elementwise and run either as a compiled per-arm loop
(numba) or on whole field-major arrays (numpy), the two backends of
:class:`sync_env.agents.kernels.ArmLaw`; the two must agree bit for bit (the RBF law's Ŵᵀφ to
rounding, relative 1e-12: the patch walk sums in another order), and
the two-link backstepping law written out must agree with its matrix form
M α̇ + C α + g (which any other LagrangianModel runs) to rounding.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from sync_env.agents import BacksteppingController, PDController, RBFAdaptiveController, kernels
from sync_env.agents.errors import LocalErrorsLaw
from sync_env.agents.rbf_network import law_step, working_network

import sync_env
from sync_env import graph
from sync_env.fronts.vector_env import SyncVectorEnv
from sync_env.kernels import DISABLE_ENV
from sync_env.observation import ObservationLayout
from sync_env.robot import TwoLinkArm

GRAPHS = {
    "paper": {},
    # max degree 6: more neighbour slots than the paper's 2, some padded
    "random12": {"graph": graph.random_connected(12, seed=3, average_degree=4.0)},
}
LAWS = {
    "backstepping": lambda specs: BacksteppingController(specs),
    "backstepping-paper": lambda specs: BacksteppingController(specs, variant="paper"),
    "pd": lambda specs: PDController(specs, feedforward_inertia=0.1),
    "rbf": lambda specs: RBFAdaptiveController(specs),
    "rbf-paper": lambda specs: RBFAdaptiveController(specs, preset="paper", variant="paper"),
    "rbf-composite": lambda specs: RBFAdaptiveController(specs, preset="rl-sampled"),  # linear factors, RLS
    "rbf-filtered": lambda specs: RBFAdaptiveController(specs, preset="rl"),  # filtered RLS, P-weighted Γ
}
needs_jit = pytest.mark.skipif(not kernels.available(), reason="numba unavailable or disabled")


class ShiftedArm(TwoLinkArm):
    """The two-link arm under another type: controllers must take the generic path."""


def observations(graph_name: str, dtype: str, num_envs: int = 16, steps: int = 40) -> tuple:
    """(agent specs, observations (steps, B, m, dim)) of a vector env driven by random
    torques from a spread of initial states, so every field takes varied values."""
    sc = sync_env.make_scenario(
        "paper", broadcast={"position": "all"}, initial={"q": np.array([0.3, -0.2])}, **GRAPHS[graph_name]
    )
    env = SyncVectorEnv(sc, num_envs=num_envs, obs_dtype=dtype)
    obs, _ = env.reset(seed=7)
    rng = np.random.default_rng(1)
    out = []
    for _ in range(steps):
        out.append(obs.copy())
        obs, *_ = env.step(rng.uniform(-20.0, 20.0, (num_envs, env.num_agents, 2)))
    return env.agent_specs, np.stack(out)


def run(controller, batches: np.ndarray) -> np.ndarray:
    """Torques for each batch in turn (the hold compensation carries state across)."""
    return np.stack([controller(obs) for obs in batches])


@needs_jit
@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("graph_name", list(GRAPHS))
@pytest.mark.parametrize("law", list(LAWS))
def test_compiled_and_numpy_paths_give_the_same_bits(law, graph_name, dtype, monkeypatch):
    specs, batches = observations(graph_name, dtype)
    compiled = LAWS[law](specs)
    monkeypatch.setenv(DISABLE_ENV, "1")
    plain = LAWS[law](specs)
    assert (compiled.backend, plain.backend) == ("numba", "numpy")
    if law.startswith("rbf"):  # Ŵᵀφ is summed in another order: rounding, not bits (agents/rbf.py)
        # composite learning feeds that rounding back through the least-squares step, whose
        # P(0) = 1000·I amplifies it on these random torques (one step: test_rbf_composite)
        rtol = 1e-6 if law in ("rbf-composite", "rbf-filtered") else 1e-12
        np.testing.assert_allclose(run(compiled, batches), run(plain, batches), rtol=rtol, atol=1e-9)
        for name, value in plain.signals().items():
            np.testing.assert_allclose(compiled.signals()[name], value, rtol=rtol, atol=1e-9)
        return
    np.testing.assert_array_equal(run(compiled, batches), run(plain, batches))
    for name, value in plain.signals().items():
        np.testing.assert_array_equal(compiled.signals()[name], value)


@needs_jit
@pytest.mark.parametrize("floor", [0.0, 1e-12])
def test_compiled_rbf_step_matches_numpy_far_out_and_on_nan(floor, rng):
    """Inputs from the centre of the grid to far outside it (factors above, near and
    below the floor), and a NaN input, whose torque estimate must stay NaN."""
    net = dataclasses.replace(working_network(2), floor=floor)
    x = rng.normal(size=(64, 3, net.input_dim)) * rng.uniform(0.0, 30.0, size=(64, 3, 1))
    x[0, 0, 0] = np.nan
    W = rng.normal(size=(64, 3, 2, net.num_features))
    sz, leak = rng.normal(size=(64, 3, 2)), np.full(3, 0.99)
    Wc, Wn = W.copy(), W.copy()
    est = law_step(net, Wc, leak, sz, x, (True, True), compiled=True)
    ref = law_step(net, Wn, leak, sz, x, (True, True), compiled=False)
    np.testing.assert_allclose(est, ref, rtol=1e-12, atol=1e-12)
    assert np.isnan(est[0, 0]).all() and np.isnan(Wc[0, 0]).any()
    np.testing.assert_array_equal(Wc, Wn)  # NaN where NaN, the same bits elsewhere
    assert 0 < np.mean(net.features(x[1:]) == 0) < 1


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["neighbour", "paper"])
@pytest.mark.parametrize("graph_name", list(GRAPHS))
def test_two_link_law_written_out_matches_the_matrix_form(variant, graph_name):
    specs, batches = observations(graph_name, "float64")
    generic_specs = [dataclasses.replace(s, model=ShiftedArm()) for s in specs]
    fast = BacksteppingController(specs, variant=variant, hold_compensation=False)
    generic = BacksteppingController(generic_specs, variant=variant, hold_compensation=False)
    assert generic.backend == "numpy" and not generic._two_link
    tau, ref = run(fast, batches), run(generic, batches)
    # np.matmul fuses multiply-adds, the elementwise form does not: equal to rounding
    scale = np.abs(ref).max(axis=(-2, -1), keepdims=True)
    assert np.all(np.abs(tau - ref) <= 1e-12 * scale)


@pytest.mark.slow
@pytest.mark.parametrize("law", list(LAWS))
def test_float32_observations_are_read_exactly(law):
    """A float32 batch gives the bits of the same values passed as float64."""
    specs, batches = observations("paper", "float32", steps=5)
    single, double = LAWS[law](specs), LAWS[law](specs)
    np.testing.assert_array_equal(run(single, batches), run(double, batches.astype(np.float64)))


PATHS = [pytest.param(True, id="compiled", marks=needs_jit), pytest.param(False, id="numpy")]


@pytest.mark.parametrize("compiled", PATHS)
@pytest.mark.parametrize("graph_name", list(GRAPHS))
def test_local_errors_match_the_slot_sum(graph_name, compiled):
    specs, batches = observations(graph_name, "float64", steps=3)
    layout = specs[0].layout
    obs = batches[-1]
    get = layout.get
    w = (get(obs, "nbr_weight") * get(obs, "nbr_mask"))[..., None]
    b = get(obs, "leader_gain")
    q, qd = get(obs, "own_q"), get(obs, "own_qd")
    xi = np.sum(w * (q[:, :, None] - get(obs, "nbr_q")), axis=2) + b * (q - get(obs, "leader_q"))
    xi_dot = np.sum(w * (qd[:, :, None] - get(obs, "nbr_qd")), axis=2) + b * (qd - get(obs, "leader_qd"))
    err = LocalErrorsLaw(layout, compiled)(obs)
    np.testing.assert_array_equal(err.xi, xi)
    np.testing.assert_array_equal(err.xi_dot, xi_dot)


@pytest.mark.parametrize("compiled", PATHS)
def test_local_errors_without_neighbour_slots(compiled):
    """A layout with no neighbour slots leaves only the leader term b_i (x − x0)."""
    layout = ObservationLayout(n_dof=2, max_degree=0)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(4, 3, layout.dim))
    get = layout.get
    err = LocalErrorsLaw(layout, compiled)(obs)
    b = get(obs, "leader_gain")
    np.testing.assert_array_equal(err.xi, b * (get(obs, "own_q") - get(obs, "leader_q")))
    np.testing.assert_array_equal(err.xi_dot, b * (get(obs, "own_qd") - get(obs, "leader_qd")))
