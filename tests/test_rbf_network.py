"""The RBF law's separable grid network, its two backends, and its size in n joints.

Features are products of per-dimension factors (agents/rbf.py); these tests check them
against the Gaussian written out per centre, bound what the floor truncation changes,
check that the compiled patch walk and the dense numpy path agree (weights bit for
bit, Ŵᵀφ to rounding), and run the law on a stand-in n-DOF LagrangianModel for
n = 1..7.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sync_env.agents import kernels
from sync_env.agents.rbf import RBFAdaptiveController
from sync_env.agents.rbf_network import (
    GridBlock,
    RBFNetwork,
    grid_network,
    law_step,
    paper_network,
    working_network,
)

import sync_env
from sync_env import graph
from sync_env.core import SyncCore
from sync_env.leader import SinusoidLeader

needs_jit = pytest.mark.skipif(not kernels.available(), reason="numba unavailable or disabled")
RANGES = {"q": (-1.0, 1.0, 3), "qd": (-2.5, 2.5, 4), "alpha": (-2.5, 2.5, 1), "alpha_dot": (-40.0, 40.0, 5)}
INPUTS = ("q", "qd", "alpha", "alpha_dot")


def explicit_features(net: RBFNetwork, x: np.ndarray) -> np.ndarray:
    """φ_j = exp(−½ Σ_d ((x_d − c_jd)/s_d)²) centre by centre, over each block's dims."""
    out = []
    for b in net.blocks:
        for idx in itertools.product(*(range(p) for p in b.shape)):
            terms = zip(b.dims, b.axes, b.widths, idx, strict=True)
            r2 = sum(((x[..., d] - a[p]) / s) ** 2 for d, a, s, p in terms)
            out.append(np.exp(-0.5 * r2))
    return np.stack(out, axis=-1)


@pytest.mark.parametrize("structure", ["full", "joint", "additive"])
def test_separable_features_are_the_gaussians_of_the_grid(structure, rng):
    net = grid_network(INPUTS, 2, RANGES, floor=0.0, structure=structure)
    x = rng.normal(size=(50, net.input_dim)) * np.repeat([1.0, 2.0, 2.0, 30.0], 2)
    np.testing.assert_allclose(net.features(x), explicit_features(net, x), rtol=1e-12, atol=1e-300)


def test_network_size_grows_as_documented():
    """full: (Π P)^n; joint: n·Π P; additive: n·Σ P (P = 3, 4, 1, 5)."""
    for n in range(1, 8):
        assert grid_network(INPUTS, n, RANGES, structure="joint").num_features == n * 60
        assert grid_network(INPUTS, n, RANGES, structure="additive").num_features == n * 13
        assert working_network(n).num_features == 89 * n
    assert grid_network(INPUTS, 2, RANGES, structure="full").num_features == 60**2


def test_floor_truncation_bound(rng):
    """Dropped features are below the floor, so |ΔŴᵀφ| < floor·Σ_j |Ŵ_jc|."""
    floor = 1e-3
    cut = grid_network(INPUTS, 2, RANGES, floor=floor, structure="joint")
    keep = grid_network(INPUTS, 2, RANGES, floor=0.0, structure="joint")
    x = rng.normal(size=(200, cut.input_dim)) * np.repeat([1.5, 3.0, 3.0, 50.0], 2)
    phi, exact = cut.features(x), keep.features(x)
    dropped = (phi == 0) & (exact > 0)
    assert dropped.any() and np.all(exact[dropped] < floor)
    np.testing.assert_array_equal(phi[~dropped], exact[~dropped])
    W = rng.normal(size=(cut.num_features, 2))
    assert np.all(np.abs((exact - phi) @ W) < floor * np.abs(W).sum(axis=0))


def test_paper_network_keeps_its_switched_off_values():
    net = paper_network(2)
    assert net.num_features == 2
    np.testing.assert_allclose(net.features(np.zeros((1, 6))), np.exp(-600.0), rtol=1e-12)


def test_bad_networks_are_refused():
    with pytest.raises(ValueError, match="strictly increasing"):
        GridBlock((0,), (np.array([1.0, 0.0]),), (1.0,))
    with pytest.raises(ValueError, match="outside the input"):
        RBFNetwork(("q",), 2, (GridBlock((2,), (np.array([0.0]),), (1.0,)),))
    with pytest.raises(ValueError, match="structure must be"):
        grid_network(("q",), 2, {"q": (-1.0, 1.0, 3)}, structure="tensor")  # type: ignore[arg-type]
    specs = sync_env.describe_agents(sync_env.make_scenario("paper"))
    with pytest.raises(ValueError, match="built for n = 3 joints"):
        RBFAdaptiveController(specs, network=working_network(3))


@needs_jit
@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    spread=st.floats(0.1, 40.0),
    floor=st.sampled_from([0.0, 1e-12, 1e-3, 0.3]),
    structure=st.sampled_from(["full", "joint", "additive"]),
    leaks=st.booleans(),
    learns=st.booleans(),
)
def test_patch_walk_agrees_with_the_dense_step(seed, spread, floor, structure, leaks, learns):
    """Weights bit for bit; Ŵᵀφ to rounding (another summation order); weights outside
    the active patch untouched without the leak."""
    rng = np.random.default_rng(seed)
    net = grid_network(INPUTS, 2, RANGES, floor=floor, structure=structure)
    B, m = 3, 4
    x = rng.normal(size=(B, m, net.input_dim)) * spread
    W = rng.normal(size=(B, m, 2, net.num_features))
    leak, sz = rng.uniform(0.9, 1.0, m), rng.normal(size=(B, m, 2))
    Wc, Wn = W.copy(), W.copy()
    est_c = law_step(net, Wc, leak, sz, x, (leaks, learns), compiled=True)
    est_n = law_step(net, Wn, leak, sz, x, (leaks, learns), compiled=False)
    np.testing.assert_array_equal(Wc, Wn)
    scale = np.abs(W).sum(axis=-1)  # Σ_j |Ŵ_jc| bounds Ŵᵀφ
    assert np.all(np.abs(est_c - est_n) <= 1e-14 * scale)
    if not leaks:
        inactive = net.features(x)[:, :, None, :] == 0
        np.testing.assert_array_equal(
            Wc[np.broadcast_to(inactive, W.shape)], W[np.broadcast_to(inactive, W.shape)]
        )


# ----------------------------------------------------------------------------- any n


@dataclass(frozen=True)
class ChainParams:
    """Stand-in robot: link inertia (kg·m²), coupling inertia (kg·m²), gravity load (N·m)."""

    inertia: float = 1.0
    coupling: float = 0.2
    load: float = 5.0


class ChainModel:
    """A stand-in n-DOF LagrangianModel: M = a·I + b·11ᵀ (constant, SPD), C = 0 (so
    Ṁ − 2C = 0 is skew), g_k = c·cos q_k (from P = c Σ sin q_k)."""

    name: ClassVar[str] = "chain"
    params_type: ClassVar[type] = ChainParams

    def __init__(self, n: int) -> None:
        self.n_dof = n

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ChainModel) and other.n_dof == self.n_dof

    def __hash__(self) -> int:
        return hash(("chain", self.n_dof))

    def stack_params(self, robots: tuple[Any, ...]) -> np.ndarray:
        return np.array([[r.inertia, r.coupling, r.load] for r in robots], dtype=float)

    def mass_matrix(self, q: np.ndarray, params: np.ndarray) -> np.ndarray:
        n = self.n_dof
        a, b = params[..., 0, None, None], params[..., 1, None, None]
        return np.broadcast_to(a * np.eye(n) + b * np.ones((n, n)), (*q.shape, n))

    def coriolis_matrix(self, q: np.ndarray, qd: np.ndarray, params: np.ndarray) -> np.ndarray:
        return np.zeros((*q.shape, self.n_dof))

    def gravity(self, q: np.ndarray, params: np.ndarray) -> np.ndarray:
        return params[..., 2, None] * np.cos(q)

    def forward_dynamics(
        self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, params: np.ndarray
    ) -> np.ndarray:
        M = self.mass_matrix(q, params)
        return np.linalg.solve(M, (tau - self.gravity(q, params))[..., None])[..., 0]

    def energy(self, q: np.ndarray, qd: np.ndarray, params: np.ndarray) -> np.ndarray:
        M = self.mass_matrix(q, params)
        return 0.5 * np.einsum("...i,...ij,...j->...", qd, M, qd) + params[..., 2] * np.sin(q).sum(-1)

    def forward_kinematics(self, q: np.ndarray, params: np.ndarray) -> np.ndarray:
        angles = np.cumsum(q, axis=-1)
        steps = np.stack([np.cos(angles), np.sin(angles)], -1) * 0.5
        base = np.zeros((*q.shape[:-1], 1, 2))
        return np.concatenate([base, np.cumsum(steps, axis=-2)], axis=-2)

    def reach(self, params: np.ndarray) -> np.ndarray:
        return np.full(params.shape[:-1], 0.5 * self.n_dof)


@pytest.mark.parametrize("n", range(1, 8))
def test_the_law_builds_and_tracks_on_an_n_dof_model(n):
    """On a ring of 3 stand-in arms: the working network's size is 89n, the law acts
    with finite torques of shape (B, m, n) and learns (the error with learning is
    below the error with Γ = 0 once it has adapted)."""
    leader = SinusoidLeader(amplitude=(0.3,) * n, frequency=(0.2,) * n, phase=(0.0,) * n, offset=(0.0,) * n)
    sc = sync_env.make_scenario(
        "paper",
        model=ChainModel(n),
        robots=(ChainParams(),),
        leader=leader,
        graph=graph.ring(3, pinned=[0]),
        initial={"q": np.full(n, 0.1), "qd": np.zeros(n)},
        horizon=4.0,
    )
    specs = sync_env.describe_agents(sc)
    errors = {}
    for gamma in (None, 0.0):
        law = RBFAdaptiveController(specs, gamma=gamma)
        assert law.network.num_features == 89 * n
        core = SyncCore(sc, num_envs=2, obs_dtype=np.float64)
        obs = core.reset(seed=0)
        law.reset(num_envs=2)
        late = []
        for step in range(sc.max_steps):
            tau = law(obs)
            assert tau.shape == (2, 3, n) and np.all(np.isfinite(tau))
            res = core.step(tau)
            obs = res.obs
            if step * sc.dt >= 2.0:
                q0 = sc.leader.evaluate(np.array([(step + 1) * sc.dt]))[0][0]
                late.append(np.abs(core.q - q0).max())
        errors[gamma] = max(late)
    assert errors[None] < errors[0.0]
