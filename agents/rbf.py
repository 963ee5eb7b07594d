"""The RBF neural-network adaptive law (DESIGN.md §4; paper Section 3.2), corrected.

The model term H_i = M_i α̇_i + C_i α_i + g_i is unknown to the controller (it uses no
M, C or g); a Gaussian RBF network learns it online:

    τ_i     = Ŵ_iᵀ φ(x_i) − p_i ξ_i − k_z,i z_i               (neighbour-only, default)
    τ_i     = Ŵ_iᵀ φ(x_i) − p_i e_i − k_z,i z_i               (variant="paper", eq. 31)
    dŴ_i/dt = −Γ_i (φ(x_i) z_iᵀ + σ_i Ŵ_i),   Ŵ_i(0) = Ŵ_init (zeros unless loaded)

with φ_j(x) = exp(−½ ‖(x − c_j) / s‖²). The paper's eq. 37 has the opposite sign for
τ = +Ŵᵀφ; this is the sign that makes ½ tr(W̃ᵀΓ⁻¹W̃) cancel the z-cross term.

Network structure (:class:`RBFNetwork`): the features are the concatenation of
blocks, each a Cartesian grid of Gaussians over some of the input dimensions. A grid
Gaussian is a product of one factor per dimension, exp(−½((x_d − a_d,p)/s_d)²), so a
block of P_1·…·P_k centres costs P_1 + … + P_k exponentials and the outer product of
the factor vectors, not an exp per centre. Factors below ``floor`` are set to 0, so
only the patch of centres whose factors all pass (a box around x on the grid) is
active: the compiled path reads and updates only those weights (and, with σ > 0,
leaks every weight). How the size grows with the n joints: a full grid over the
inputs' n·len(inputs) dimensions has Π P_d = (Π_input P)^n centres; ``structure=
"joint"`` gives one block per joint c over (input_1,c, input_2,c, …), n·Π_input P
centres; ``"additive"`` one block per dimension, n·Σ_input P. Ŵ has n outputs per
centre, so a joint-structured network has n²·Π_input P weights per follower.

Discretisation: once per control step k, after the torque τ_k has been computed
with Ŵ_k, the weights take one explicit-Euler step over the control period dt,
Ŵ_{k+1} = Ŵ_k − dt·Γ (φ(x_k) z_kᵀ + σ Ŵ_k), with φ and z sampled at t_k (held over the
period like the torque). The leak alone needs dt·Γ·σ < 2; the learning loop closes
through the arm (z responds to Ŵ over many steps); see PRESETS for the measured limits.

Ŵ is explicit per-env, per-follower state of shape (B, m, N, n) (N features, n
joints), the law's part of the controller's state (:class:`RBFState`, see
:mod:`agents.base`); ``reset(mask)`` / ``reset_state`` return the selected envs to
Ŵ_init. ``save_weights`` / ``load_weights`` store and restore the wrapper's (npz,
written atomically).

Backends: the factors are computed on numpy on both (the same bits); the numpy path
forms φ densely and takes Ŵᵀφ by a matmul, the compiled path (:func:`patch_loop`)
walks each block's active patch. φ and the weight step give the same bits on both;
Ŵᵀφ is summed in another order (the matmul's against the patch's), so torques agree
to rounding, not bit for bit: per step within 1e-14·Σ_j |Ŵ_jc| (tests/test_rbf_network.py),
torques over 40 steps within a relative 1e-12 (tests/test_controller_kernels.py).
"""

from __future__ import annotations

import functools
import json
import math
import os
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents import kernels
from agents.base import (
    Controller,
    SpecsLike,
    State,
    damping_gain,
    named_preset,
    preset_gain,
    require_leader_signals,
)
from agents.errors import LocalErrors, LocalErrorsLaw, feedback, virtual_control
from agents.layout import views
from sync_env.files import write_atomic

FloatArray = NDArray[np.float64]
Variant = Literal["neighbour", "paper"]
Structure = Literal["full", "joint", "additive", "joint+additive"]
Learning = Literal["gradient", "composite"]
MAX_COVARIANCE_BYTES = 4 * 2**30  # composite learning's B·m N×N matrices, float64
MAX_FEATURES = 200_000  # per follower; Ŵ has n times as many weights per env

# input signals the network may read, each n-dimensional; "alpha"/"alpha_dot" are the
# locally computed virtual control α_i and its rate α̇_i (DESIGN.md §2)
INPUTS: dict[str, str] = {
    "q": "own joint angles q_i, rad",
    "qd": "own joint velocities q̇_i, rad/s",
    "alpha": "virtual control α_i, rad/s",
    "alpha_dot": "its rate α̇_i, rad/s²",
    "leader_q": "leader position q0, rad (only where received)",
    "leader_qd": "leader velocity q̇0, rad/s",
}


@dataclass(frozen=True, eq=False)
class GridBlock:
    """A Cartesian grid of Gaussians over some input dimensions, optionally times
    some inputs themselves.

    φ_(p_1…p_k)(x) = Π_t f_t(x), f_t = exp(−½ ((x_dims[t] − axes[t][p_t]) / widths[t])²)
    for a Gaussian dimension and f_t = (x_dims[t] − axes[t][0]) / widths[t] (one point)
    for a ``linear`` one; flattened in row-major order (the last dimension fastest),
    P_1·…·P_k features. Linear dimensions let a network be linear in an input where the
    function is (H is linear in α̇ and bilinear in (q̇, α): :func:`structured_network`).

    Attributes:
        dims: indices into the input x of the block's dimensions (distinct).
        axes: per dimension, the strictly increasing centre coordinates, in its units
            (a linear dimension: one offset).
        widths: per dimension, s > 0, same units (a linear dimension: its scale).
        linear: per dimension, True for a linear factor (default: none).
    """

    dims: tuple[int, ...]
    axes: tuple[FloatArray, ...]
    widths: tuple[float, ...]
    linear: tuple[bool, ...] | None = None

    def __post_init__(self) -> None:
        k = len(self.dims)
        if k == 0 or len(self.axes) != k or len(self.widths) != k or len(set(self.dims)) != k:
            raise ValueError(
                f"a GridBlock needs one axis and one width per distinct dimension, got dims {self.dims}, "
                f"{len(self.axes)} axes, {len(self.widths)} widths"
            )
        linear = (False,) * k if self.linear is None else tuple(bool(v) for v in self.linear)
        if len(linear) != k:
            raise ValueError(f"GridBlock linear must have one flag per dimension ({k}), got {self.linear}")
        if any(lin and np.size(a) != 1 for lin, a in zip(linear, self.axes, strict=True)):
            raise ValueError("a linear GridBlock dimension has exactly one axis point (its offset)")
        object.__setattr__(self, "linear", linear)
        axes = []
        for d, a, s in zip(self.dims, self.axes, self.widths, strict=True):
            a = np.array(a, dtype=float).reshape(-1)
            if not (isinstance(d, (int, np.integer)) and d >= 0):
                raise ValueError(f"GridBlock dims must be non-negative integers, got {self.dims}")
            if a.size == 0 or not np.all(np.isfinite(a)) or np.any(np.diff(a) <= 0):
                raise ValueError(f"the axis of dimension {d} must be finite and strictly increasing, got {a}")
            if not (math.isfinite(s) and s > 0):
                raise ValueError(f"the width of dimension {d} must be finite and > 0, got {s}")
            a.setflags(write=False)
            axes.append(a)
        object.__setattr__(self, "dims", tuple(int(d) for d in self.dims))
        object.__setattr__(self, "axes", tuple(axes))
        object.__setattr__(self, "widths", tuple(float(s) for s in self.widths))

    @functools.cached_property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.size for a in self.axes)

    @property
    def num_features(self) -> int:
        return math.prod(self.shape)


@dataclass(frozen=True, eq=False)
class RBFNetwork:
    """Gaussian features on an input built from ``inputs``: the concatenation of the
    features of its grid blocks (see the module docstring).

    Attributes:
        inputs: names from :data:`INPUTS`, concatenated in order into x; each is n-dimensional
            (x has d = n·len(inputs) entries, joint-fastest: input k's joint c is x[k·n + c]).
        n: joints.
        blocks: the grid blocks, each over some of the d dimensions.
        floor: factors below this are set to exactly 0 (0: keep every value). Every
            feature dropped has a factor below ``floor`` (and the others ≤ 1), so the
            truncation changes the torque Ŵᵀφ of joint c by less than floor·Σ_j |Ŵ_jc|
            and leaves the weights outside the active patch unchanged by the learning
            term. It also keeps far Gaussians out of subnormal numbers (~100x slower).
    """

    inputs: tuple[str, ...]
    n: int
    blocks: tuple[GridBlock, ...]
    floor: float = 0.0
    _meta: tuple[Any, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        unknown = [i for i in self.inputs if i not in INPUTS]
        if not self.inputs or unknown:
            raise ValueError(
                f"RBFNetwork inputs must be a non-empty subset of {list(INPUTS)}, got {self.inputs}"
            )
        if not (isinstance(self.n, (int, np.integer)) and self.n >= 1):
            raise ValueError(f"RBFNetwork n (joints) must be a positive integer, got {self.n!r}")
        if not self.blocks or not all(isinstance(b, GridBlock) for b in self.blocks):
            raise ValueError("RBFNetwork blocks must be a non-empty sequence of GridBlock")
        d = self.n * len(self.inputs)
        bad = [b.dims for b in self.blocks if max(b.dims) >= d]
        if bad:
            raise ValueError(f"block dimensions {bad} are outside the input's {d} dimensions")
        if not (isinstance(self.floor, (int, float)) and 0.0 <= self.floor < 1.0):
            raise ValueError(f"floor must be in [0, 1), got {self.floor!r}")
        object.__setattr__(self, "inputs", tuple(self.inputs))
        object.__setattr__(self, "blocks", tuple(self.blocks))
        object.__setattr__(self, "_meta", _block_meta(self.blocks))

    @property
    def num_features(self) -> int:
        return sum(b.num_features for b in self.blocks)

    @property
    def input_dim(self) -> int:
        return self.n * len(self.inputs)

    @property
    def num_factors(self) -> int:
        """Σ over blocks and their dimensions of the points on the axis: the exponentials per input."""
        return sum(sum(b.shape) for b in self.blocks)

    def factors(self, x: FloatArray) -> FloatArray:
        """Every block's per-dimension factors for inputs (..., d), concatenated in block
        then dimension order: (..., num_factors), in [0, 1], those below ``floor`` set to 0."""
        dim, centre, width, linear = self._meta[5:]
        u = (x[..., dim] - centre) / width  # one gather and four passes over (..., F)
        if linear is None:
            u *= u
            u *= -0.5
            f = np.exp(u, out=u)
            if self.floor > 0.0:
                f[f < self.floor] = 0.0
            return f
        gauss = ~linear
        g = np.exp(-0.5 * u[..., gauss] ** 2)
        if self.floor > 0.0:
            g[g < self.floor] = 0.0
        u[..., gauss] = g
        return u

    def features(self, x: FloatArray) -> FloatArray:
        """φ(x) for inputs (..., d): shape (..., N), in [0, 1]."""
        return self._features_from(self.factors(np.asarray(x, dtype=float)))

    def _features_from(self, f: FloatArray) -> FloatArray:
        """φ from :meth:`factors`: each block's outer product, factors multiplied in
        dimension order (as :func:`patch_loop` does, so the same bits)."""
        out, start = [], 0
        for b in self.blocks:
            phi = None
            for p in b.shape:
                g = f[..., start : start + p]
                start += p
                phi = g if phi is None else (phi[..., :, None] * g[..., None, :]).reshape(*g.shape[:-1], -1)
            out.append(phi)
        return out[0] if len(out) == 1 else np.concatenate(out, axis=-1)

    def describe(self) -> dict[str, Any]:
        return {
            "inputs": list(self.inputs),
            "n": self.n,
            "num_features": self.num_features,
            "floor": self.floor,
            "blocks": [
                {
                    "dims": list(b.dims),
                    "points": list(b.shape),
                    "low": [float(a[0]) for a in b.axes],
                    "high": [float(a[-1]) for a in b.axes],
                    "widths": list(b.widths),
                    **({"linear": list(b.linear)} if any(b.linear) else {}),
                }
                for b in self.blocks
            ],
        }

    def signature(self) -> str:
        """Every centre coordinate and width, as JSON: two networks with the same
        signature have the same features (stored with saved weights)."""
        blocks = [
            {
                "dims": list(b.dims),
                "axes": [a.tolist() for a in b.axes],
                "widths": list(b.widths),
                **({"linear": list(b.linear)} if any(b.linear) else {}),  # older files have none
            }
            for b in self.blocks
        ]
        return json.dumps({"inputs": list(self.inputs), "n": self.n, "blocks": blocks})


def _block_meta(blocks: Sequence[GridBlock]) -> tuple[NDArray[Any], ...]:
    """Index tables of :func:`patch_loop`: per block its first feature and its first
    dimension row (nb + 1 entries each); per dimension row its first factor, its
    points and its stride in the block's flat feature index; per factor its input
    dimension, centre and width (:meth:`RBFNetwork.factors`)."""
    feat, row, start, length, stride = [0], [0], [], [], []
    dim, centre, width, linear = [], [], [], []
    f0 = 0
    for b in blocks:
        shape = b.shape
        for t, p in enumerate(shape):
            start.append(f0)
            length.append(p)
            stride.append(math.prod(shape[t + 1 :]))
            f0 += p
            dim += [b.dims[t]] * p
            centre += b.axes[t].tolist()
            width += [b.widths[t]] * p
            linear += [b.linear[t]] * p
        feat.append(feat[-1] + b.num_features)
        row.append(row[-1] + len(shape))
    ints = tuple(np.array(v, dtype=np.int64) for v in (feat, row, start, length, stride, dim))
    lin = np.array(linear, dtype=bool) if any(linear) else None  # None: all Gaussian, the fast path
    return (*ints, np.array(centre), np.array(width), lin)


def grid_network(
    inputs: tuple[str, ...],
    n: int,
    ranges: dict[str, tuple[ArrayLike, ArrayLike, int]],
    floor: float = 1e-12,
    structure: Structure = "full",
) -> RBFNetwork:
    """Centres on Cartesian grids: ``ranges[name] = (low, high, points)`` per input,
    low and high either numbers (the same for each of its n joints) or one per joint
    (n entries, as :func:`leader_network` builds); the width of each dimension is its grid
    spacing (the full range when it has one point), so neighbouring Gaussians overlap
    at e^(−1/2). ``structure``: "full", one grid over every dimension ((Π P)^n
    centres); "joint", one grid per joint c over the inputs' c-th components
    (n·Π P); "additive", one 1-D grid per dimension (n·Σ P); a sum such as
    "joint+additive" concatenates the blocks of each. ``floor``: see :class:`RBFNetwork`."""
    per_dim = []
    for name in inputs:
        if name not in ranges:
            raise ValueError(f"grid_network needs a (low, high, points) range for input {name!r}")
        lo_in, hi_in, pts = ranges[name]
        lo = np.broadcast_to(np.asarray(lo_in, dtype=float), (n,)) if np.size(lo_in) in (1, n) else None
        hi = np.broadcast_to(np.asarray(hi_in, dtype=float), (n,)) if np.size(hi_in) in (1, n) else None
        if lo is None or hi is None or not (isinstance(pts, int) and pts >= 1 and np.all(hi > lo)):
            raise ValueError(
                f"range of {name!r} must be (low < high, points >= 1), low and high numbers or "
                f"one per joint ({n}), got {ranges[name]}"
            )
        for c in range(n):
            a, b = float(lo[c]), float(hi[c])
            ax = np.linspace(a, b, pts) if pts > 1 else np.array([(a + b) / 2])
            per_dim.append((ax, (b - a) / (pts - 1) if pts > 1 else b - a))
    dims = list(range(len(per_dim)))  # input k's joint c is dimension k·n + c
    groups: list[list[int]] = []
    for part in str(structure).split("+"):
        if part == "full":
            groups += [dims]
        elif part == "joint":
            groups += [[d for d in dims if d % n == c] for c in range(n)]
        elif part == "additive":
            groups += [[d] for d in dims]
        else:
            raise ValueError(
                f"structure must be 'full', 'joint', 'additive' or a sum such as 'joint+additive', "
                f"got {structure!r}"
            )
    size = sum(math.prod(per_dim[d][0].size for d in g) for g in groups)
    if size > MAX_FEATURES:
        raise ValueError(
            f"a {structure!r} grid over these ranges has {size} centres for n = {n} joints (limit "
            f"{MAX_FEATURES}); use structure='joint' or 'joint+additive', which grow linearly in n"
        )
    blocks = tuple(
        GridBlock(tuple(g), tuple(per_dim[d][0] for d in g), tuple(per_dim[d][1] for d in g)) for g in groups
    )
    return RBFNetwork(inputs=tuple(inputs), n=n, blocks=blocks, floor=floor)


def paper_network(n: int = 2) -> RBFNetwork:
    """The paper's Case 2 network: two Gaussians, both centred at 100 in every
    dimension, γ² = 50, on x = [q_i, q̇_i, q0] (two one-point grids). Every reachable
    input is ≈100 away in each of the 3n dimensions, so φ = exp(−‖x − c‖²/100) ≈
    exp(−600) ≈ 3e-261 at x = 0 and below 1e-254 wherever |q|, |q0| ≤ 0.75 rad and
    |q̇| ≤ 2 rad/s (n = 2): the network is switched off in practice (DESIGN.md:
    φ ≈ 1e-259). No floor, so the features keep those values."""
    d = 3 * n
    one = GridBlock(tuple(range(d)), (np.array([100.0]),) * d, (math.sqrt(50.0),) * d)
    return RBFNetwork(inputs=("q", "qd", "leader_q"), n=n, blocks=(one, one), floor=0.0)


def working_network(n: int = 2) -> RBFNetwork:
    """A network that learns H_i in the paper case within seconds, of any n joints.

    x_i = [q_i, q̇_i, α_i, α̇_i] (all local to follower i). Per joint, q on 5 points in
    ±1 rad, q̇ on 3 points in ±2.5 rad/s, α̇ on 5 points in ±20 rad/s², each Gaussian as
    wide as its grid spacing; α, which equals q̇ up to z, on one wide Gaussian (5 rad/s).
    ``structure="joint+additive"``: one grid per joint c over (q_c, q̇_c, α_c, α̇_c)
    (75 centres), which holds the joint's own products such as M_cc(q) α̇_c, plus a
    1-D grid per dimension (14 per joint), which holds the cross-joint terms that are
    nearly additive, M_cl α̇_l and g's dependence on the other joints. N = 89·n (178
    for the two-link arm, 623 for a 7-DOF arm) and n·N = 89·n² weights per follower:
    linear in n features, where one grid over all 4n dimensions would have 75^n.
    Measured on ``paper`` (working preset, RMS tracking over 5–20 s, largest error
    after 5 s): this network 6.6e-5 rad, 5.6e-4 rad; with q̇ on 5 points 7.4e-5,
    6.2e-4; the joint grids alone (q̇ on 5 points) 1.1e-4, 6.4e-4; the old full grid
    of 2025 centres over 3, 3, 1, 5 points (Table 2 gains, Γ = 500) 2.2e-4, 1.2e-3.
    """
    return grid_network(
        ("q", "qd", "alpha", "alpha_dot"),
        n,
        {"q": (-1.0, 1.0, 5), "qd": (-2.5, 2.5, 3), "alpha": (-2.5, 2.5, 1), "alpha_dot": (-20.0, 20.0, 5)},
        structure="joint+additive",
    )


def full_grid_network(n: int = 2) -> RBFNetwork:
    """The first working network: one full grid over x_i = [q_i, q̇_i, α_i, α̇_i], per
    joint q on 3 points in ±1 rad, q̇ on 3 in ±2.5 rad/s, α on one wide Gaussian
    (5 rad/s), α̇ on 5 in ±40 rad/s², each as wide as its grid spacing: 45^n centres
    (2025 for the two-link arm; refused past n = 3, see :func:`grid_network`). Its
    broad, overlapping Gaussians give a large ‖φ‖² per unit Γ, which the ``rl``
    preset's 10 ms hold needs (measured there: 0.033 rad RMS over 5–10 s against 0.32
    with :func:`working_network` at the same gains)."""
    return grid_network(
        ("q", "qd", "alpha", "alpha_dot"),
        n,
        {"q": (-1.0, 1.0, 3), "qd": (-2.5, 2.5, 3), "alpha": (-2.5, 2.5, 1), "alpha_dot": (-40.0, 40.0, 5)},
    )


def leader_network(
    q_low: ArrayLike,
    q_high: ArrayLike,
    qd_max: ArrayLike,
    qdd_max: ArrayLike,
    q_margin: float = 0.2,
    qd_scale: float = 2.0,
    qdd_scale: float = 10.0,
) -> RBFNetwork:
    """The :func:`working_network` layout (``joint+additive``, q on 5, q̇ on 3, α on 1,
    α̇ on 5 points per joint, N = 89·n) placed on a robot's own operating region
    instead of the paper arm's ±1 rad: per joint, q spans the leader's range
    [q_low, q_high] (rad, n entries; e.g. its extremes over the horizon) widened by
    ``q_margin`` rad each side, q̇ and α span ±qd_scale·max(q̇0) (rad/s), α̇ spans
    ±qdd_scale·max(q̈0) (rad/s²; α̇ = q̈0 − kξ̇ is larger than q̈0 while the followers
    converge). qd_max, qdd_max: the leader's largest |q̇0|, |q̈0| per joint (n entries or
    one number); a joint the leader holds still gets 0.1 rad/s and 0.1 rad/s² floors."""
    lo = np.asarray(q_low, dtype=float).reshape(-1)
    hi = np.asarray(q_high, dtype=float).reshape(-1)
    n = lo.size
    if hi.size != n or n == 0 or not np.all(np.isfinite(lo)) or not np.all(hi >= lo):
        raise ValueError(f"q_low and q_high must be n finite angles with q_low <= q_high, got {lo}, {hi}")
    if not (q_margin > 0 and qd_scale > 0 and qdd_scale > 0):
        raise ValueError(
            f"q_margin, qd_scale and qdd_scale must be > 0, got {q_margin}, {qd_scale}, {qdd_scale}"
        )
    qd = qd_scale * np.maximum(np.broadcast_to(np.abs(np.asarray(qd_max, dtype=float)), (n,)), 0.1)
    qdd = qdd_scale * np.maximum(np.broadcast_to(np.abs(np.asarray(qdd_max, dtype=float)), (n,)), 0.1)
    return grid_network(
        ("q", "qd", "alpha", "alpha_dot"),
        n,
        {
            "q": (lo - q_margin, hi + q_margin, 5),
            "qd": (-qd, qd, 3),
            "alpha": (-qd, qd, 1),
            "alpha_dot": (-qdd, qdd, 5),
        },
        structure="joint+additive",
    )


def structured_network(
    n: int = 2,
    q_low: ArrayLike = -1.0,
    q_high: ArrayLike = 1.0,
    q_points: int = 5,
    accel_scale: float = 10.0,
    rate_scale: float = 2.0,
    q_basis: Literal["full", "joint"] | None = None,
    coriolis: bool = True,
) -> RBFNetwork:
    """A network shaped like H_i = M(q)α̇ + C(q, q̇)α + g(q): Gaussians in q only,
    multiplied by the terms H is made of. H is linear in α̇ and, C being linear in q̇,
    bilinear in (q̇, α), so with a basis φ_p(q) the features

        φ_p(q),   φ_p(q)·α̇_l / accel_scale,   φ_p(q)·(q̇_k / rate_scale)(α_l / rate_scale)

    (k, l = 1..n) hold g, M and C exactly where the basis holds their q-dependence: the
    structure of Ge, Lee & Harris (1998), who approximate M, C and g by separate
    networks. Outside the range of α̇ and q̇ the features extrapolate linearly, as H
    does, which a Gaussian grid over α̇ cannot; that is what lets a least-squares
    estimate learned on measured accelerations (``learning="composite"``) be used at the
    law's α̇ (measured on ``rl``: 1.0e-4 rad RMS over 5–10 s against 0.03 for the
    gradient law, preset ``rl``).

    Args:
        n: joints. q_low, q_high: the q range of the basis, rad (numbers or n entries).
        q_points: Gaussians per joint on it, each as wide as the spacing.
        accel_scale: rad/s², rate_scale: rad/s: divide α̇, q̇ and α so features are O(1).
        q_basis: "full", one grid over every joint (q_points^n Gaussians); "joint", one
            1-D grid per joint (n·q_points; what H's q-dependence cannot be summed from
            is then lost). Default: "full" for n ≤ 2, else "joint".
        coriolis: include the n² q̇_k α_l terms (False: N = G·(1 + n), for slow
            motions of many joints, where C(q, q̇)α is small and n² blocks are costly).

    N = G·(1 + n + n²) features with G basis functions: 175 for the two-link arm.
    """
    if not (isinstance(q_points, int) and q_points >= 2):
        raise ValueError(f"q_points must be an integer >= 2, got {q_points!r}")
    if not (accel_scale > 0 and rate_scale > 0 and math.isfinite(accel_scale) and math.isfinite(rate_scale)):
        raise ValueError(
            f"accel_scale and rate_scale must be finite and > 0, got {accel_scale}, {rate_scale}"
        )
    basis = ("full" if n <= 2 else "joint") if q_basis is None else q_basis
    if basis not in ("full", "joint"):
        raise ValueError(f"q_basis must be 'full' or 'joint', got {q_basis!r}")
    lo = np.broadcast_to(np.asarray(q_low, dtype=float), (n,))
    hi = np.broadcast_to(np.asarray(q_high, dtype=float), (n,))
    if not (np.all(np.isfinite(lo)) and np.all(hi > lo)):
        raise ValueError(f"q_low < q_high must hold for every joint, got {q_low}, {q_high}")
    axes = [np.linspace(lo[c], hi[c], q_points) for c in range(n)]
    widths = [float(a[1] - a[0]) for a in axes]
    groups = [list(range(n))] if basis == "full" else [[c] for c in range(n)]
    qd, alpha, alpha_dot = n, 2 * n, 3 * n  # first dimension of each input in x
    multipliers: list[list[tuple[int, float]]] = [[]]  # (dimension, scale) of each linear factor
    multipliers += [[(alpha_dot + c, accel_scale)] for c in range(n)]
    if coriolis:
        multipliers += [[(qd + k, rate_scale), (alpha + c, rate_scale)] for k in range(n) for c in range(n)]
    zero = np.zeros(1)
    blocks = tuple(
        GridBlock(  # linear factors first: the last dimension (a q axis) is the inner loop
            tuple([d for d, _ in lin] + g),
            tuple([zero] * len(lin) + [axes[c] for c in g]),
            tuple([s for _, s in lin] + [widths[c] for c in g]),
            tuple([True] * len(lin) + [False] * len(g)),
        )
        for lin in multipliers
        for g in groups
    )
    return RBFNetwork(inputs=("q", "qd", "alpha", "alpha_dot"), n=n, blocks=blocks, floor=1e-12)


def leader_structured_network(
    q_low: ArrayLike,
    q_high: ArrayLike,
    qd_max: ArrayLike,
    qdd_max: ArrayLike,
    q_margin: float = 0.2,
    q_points: int = 3,
    coriolis: bool = False,
) -> RBFNetwork:
    """:func:`structured_network` placed on a robot's operating region, as
    :func:`leader_network` places the Gaussian grid: per joint the basis spans the
    leader's range [q_low, q_high] (rad) widened by ``q_margin`` each side, on
    ``q_points`` Gaussians of a 1-D basis per joint; α̇ is scaled by 1.5·max|q̈0| and q̇,
    α by max|q̇0| (floors 0.1 rad/s², 0.1 rad/s), so the linear factors are O(1) on the
    leader's motion. Without the Coriolis terms by default (slow leaders, many joints):
    N = 3n·(1 + n), 126 for the UR5 (774 with them). Measured on ur5 (composite
    learning, 10 s): at most 5.7e-4 rad from 5 s on, peak 46 N·m, 10 s of wall-clock;
    with the Coriolis terms 4.9e-4 rad, peak 100 N·m, 50 s."""
    lo = np.asarray(q_low, dtype=float).reshape(-1)
    hi = np.asarray(q_high, dtype=float).reshape(-1)
    n = lo.size
    if hi.size != n or n == 0 or not np.all(np.isfinite(lo)) or not np.all(hi >= lo) or not q_margin > 0:
        raise ValueError(
            f"q_low <= q_high must be n finite angles and q_margin > 0, got {lo}, {hi}, {q_margin}"
        )
    rate = max(float(np.max(np.abs(qd_max))), 0.1)
    accel = 1.5 * max(float(np.max(np.abs(qdd_max))), 0.1)
    return structured_network(
        n,
        lo - q_margin,
        hi + q_margin,
        q_points,
        accel_scale=accel,
        rate_scale=rate,
        q_basis="joint",
        coriolis=coriolis,
    )


# the network presets by name (RBFPreset.network, RBFAdaptiveController(network=...))
NETWORKS: dict[str, Callable[[int], RBFNetwork]] = {
    "paper": paper_network,
    "working": working_network,
    "full": full_grid_network,
    "structured": structured_network,
}


def patch_loop(leaks: bool, learns: bool) -> Callable[..., None]:
    """Compiled (see :mod:`agents.kernels`): ``step(W, leak, sz, fac, meta..., est)``
    for W (B, m, n, N), leak (m,) = 1 − dtΓσ, sz (B, m, n) = dtΓ z, the factors fac
    (B, m, F) of :meth:`RBFNetwork.factors` and the index tables of
    :func:`_block_meta`: writes Ŵᵀφ (with Ŵ before the step) to est (B, m, n) and
    does the weight step Ŵ ← leak·Ŵ − sz φᵀ in place, in one pass over each block's
    active patch (the box of grid points whose factors are all non-zero); with
    ``leaks`` the weights outside the patches are then scaled by the leak. φ and the
    new weights have the same bits as the numpy path's (factors multiplied in
    dimension order; the same two operations per weight); Ŵᵀφ is summed over the
    patch in grid order."""

    def step(W, leak, sz, fac, feat, row, start, length, stride, est):  # type: ignore[no-untyped-def]
        n, nb = W.shape[2], feat.shape[0] - 1
        kmax = 0
        for bl in range(nb):
            kmax = max(kmax, row[bl + 1] - row[bl])
        lo = np.empty(kmax, dtype=np.int64)
        hi = np.empty(kmax, dtype=np.int64)
        cur = np.empty(kmax, dtype=np.int64)
        prod = np.ones(kmax + 1)  # prod[t + 1]: the product of the factors of dimensions 0..t
        index = np.zeros(kmax + 1, dtype=np.int64)  # index[t + 1]: their flat offset in the block
        acc = np.empty(n)
        szl = np.empty(n)
        pmax = 0
        for bl in range(nb):
            pmax = max(pmax, feat[bl + 1] - feat[bl])
        phis = np.empty(pmax)  # φ of a patch row, or of a whole block
        visited = np.zeros(W.shape[3], dtype=np.bool_)
        for b in range(W.shape[0]):
            for i in range(W.shape[1]):
                f = fac[b, i]
                w = W[b, i]
                li = leak[i]
                for c in range(n):
                    acc[c] = 0.0
                    szl[c] = sz[b, i, c]
                for bl in range(nb):
                    k, r0, f0, f1 = row[bl + 1] - row[bl], row[bl], feat[bl], feat[bl + 1]
                    empty, full = False, True
                    for t in range(k):  # the non-zero factors of a sorted axis are contiguous
                        r = r0 + t
                        first, last = -1, -1
                        for p in range(length[r]):
                            if f[start[r] + p] != 0.0:
                                if first < 0:
                                    first = p
                                last = p
                        if first < 0:
                            empty = True
                            break
                        lo[t], hi[t], cur[t] = first, last + 1, first
                        full = full and first == 0 and last + 1 == length[r]
                    if empty:  # every feature of the block is 0: only the leak
                        if leaks:
                            for c in range(n):
                                for j in range(f0, f1):
                                    w[c, j] = w[c, j] * li
                        continue
                    track = leaks and not full
                    rl = r0 + k - 1  # the last dimension: stride 1, the inner loop
                    fl = start[rl]
                    t = 0  # the first dimension whose prefix needs recomputing
                    if full:  # the whole block: φ into a buffer, then one contiguous run per joint
                        count = 0
                        while True:
                            for u in range(t, k - 1):
                                g = f[start[r0 + u] + cur[u]]
                                prod[u + 1] = prod[u] * g if u else g
                            for p in range(length[rl]):
                                g = f[fl + p]
                                phis[count] = prod[k - 1] * g if k > 1 else g
                                count += 1
                            t = k - 2
                            while t >= 0:
                                cur[t] += 1
                                if cur[t] < hi[t]:
                                    break
                                cur[t] = lo[t]
                                t -= 1
                            if t < 0:
                                break
                        for c in range(n):
                            s_c, a_c = szl[c], 0.0
                            for jj in range(f1 - f0):
                                v = w[c, f0 + jj]
                                a_c += v * phis[jj]
                                if leaks:
                                    v = v * li
                                if learns:
                                    v = v - s_c * phis[jj]
                                w[c, f0 + jj] = v
                            acc[c] += a_c
                        continue
                    while True:
                        for u in range(t, k - 1):
                            g = f[start[r0 + u] + cur[u]]
                            prod[u + 1] = prod[u] * g if u else g
                            index[u + 1] = index[u] + cur[u] * stride[r0 + u]
                        base = f0 + index[k - 1]
                        p0, p1 = lo[k - 1], hi[k - 1]
                        for p in range(p0, p1):  # φ of this row of the patch
                            g = f[fl + p]
                            phis[p] = prod[k - 1] * g if k > 1 else g
                        for c in range(n):  # contiguous in j: the inner loop vectorises
                            s_c, a_c = szl[c], 0.0
                            for p in range(p0, p1):
                                j = base + p
                                v = w[c, j]
                                a_c += v * phis[p]
                                if leaks:
                                    v = v * li
                                if learns:
                                    v = v - s_c * phis[p]
                                w[c, j] = v
                            acc[c] += a_c
                        if track:
                            for p in range(p0, p1):
                                visited[base + p] = True
                        t = k - 2
                        while t >= 0:
                            cur[t] += 1
                            if cur[t] < hi[t]:
                                break
                            cur[t] = lo[t]
                            t -= 1
                        if t < 0:
                            break
                    if track:  # the leak of the weights outside the patch
                        for j in range(f0, f1):
                            if visited[j]:
                                visited[j] = False
                            else:
                                for c in range(n):
                                    w[c, j] = w[c, j] * li
                for c in range(n):
                    est[b, i, c] = acc[c]

    return step


JIT = kernels.Jit(modules=(__name__,))


def law_step(
    network: RBFNetwork,
    W: FloatArray,
    leak: FloatArray,
    sz: FloatArray,
    x: FloatArray,
    factors: tuple[bool, bool],
    compiled: bool,
) -> FloatArray:
    """Ŵᵀφ(x) (B, m, n), N·m, with the weights before the step, then the weight step
    Ŵ ← leak·Ŵ − sz φᵀ in place on W (B, m, n, N), with leak (m,) = 1 − dtΓσ, sz
    (B, m, n) = dtΓ z and x (B, m, d): one explicit-Euler step of
    dŴ/dt = −Γ(φ zᵀ + σŴ). Compiled (:func:`patch_loop`, the active patches only) or
    on numpy (dense φ and a matmul). ``factors`` = (leaks, learns): False skips the
    leak (σ = 0 everywhere) or the learning term (Γ = 0)."""
    leaks, learns = factors
    fac = network.factors(x)  # numpy's exp on both backends: the same bits
    if compiled:
        est = np.empty(sz.shape)
        kernels.kernel(JIT, patch_loop, leaks, learns)(W, leak, sz, fac, *network._meta[:5], est)
        return est
    phi = network._features_from(fac)  # (B, m, N)
    est = np.matmul(W, phi[..., None])[..., 0]
    if leaks:
        W *= leak[:, None, None]
    if learns:
        W -= sz[..., None] * phi[:, :, None, :]
    return est


def least_squares_step(
    cov: FloatArray,
    W: FloatArray,
    phi: FloatArray,
    applied: FloatArray,
    has: NDArray[np.bool_],
    forgetting: float,
    cap: float,
    compiled: bool,
) -> FloatArray:
    """One recursive least-squares step of composite learning, in place on P = cov
    (B, m, N, N) and Ŵ = W (B, m, n, N), for the features φ (B, m, N) of a hold period
    and its applied torque (B, m, n), N·m, in the envs where ``has`` (B,) is True:

        ε = Ŵᵀφ − τ_a,   g = P φ / (λ + φᵀ P φ),   Ŵ_c ← Ŵ_c − g ε_c,   P ← (P − g (Pφ)ᵀ) / λ

    then, with λ < 1, P scaled down to trace ``cap`` if above it. Returns ε (B, m, n)
    (0 where ``has`` is False). Compiled (:func:`rls_loop`, no temporaries of P's
    size) or on numpy; the two agree to rounding (P φ is summed in another order)."""
    if compiled:
        error = np.zeros(applied.shape)
        kernels.kernel(JIT, rls_loop, forgetting < 1.0)(cov, W, phi, applied, has, forgetting, cap, error)
        return error
    error = np.matmul(W, phi[..., None])[..., 0] - applied  # (B, m, n)
    error *= has[:, None, None]
    p_phi = np.matmul(cov, phi[..., None])[..., 0]  # (B, m, N)
    gain = p_phi / (forgetting + np.einsum("bmk,bmk->bm", phi, p_phi))[..., None]
    gain *= has[:, None, None]
    W -= error[..., None] * gain[:, :, None, :]
    cov -= gain[..., :, None] * p_phi[..., None, :]
    if forgetting < 1.0:
        cov *= np.where(has, 1.0 / forgetting, 1.0)[:, None, None, None]
        trace = np.einsum("bmkk->bm", cov)
        scale = np.where(has[:, None] & (trace > cap), cap / np.maximum(trace, 1e-300), 1.0)
        cov *= scale[..., None, None]
    return error


def rls_loop(forgets: bool) -> Callable[..., None]:
    """Compiled (see :mod:`agents.kernels`): ``step(cov, W, phi, applied, has, lam, cap,
    error)``, :func:`least_squares_step` per env and follower, P's update fused with
    the forgetting and the trace in one pass over P."""

    def step(cov, W, phi, applied, has, lam, cap, error):  # type: ignore[no-untyped-def]
        N, n = cov.shape[2], W.shape[2]
        p_phi = np.empty(N)
        inv = 1.0 / lam
        for b in range(cov.shape[0]):
            if not has[b]:
                continue
            for i in range(cov.shape[1]):
                P, f, w = cov[b, i], phi[b, i], W[b, i]
                den = lam
                for r in range(N):
                    acc = 0.0
                    for c in range(N):
                        acc += P[r, c] * f[c]
                    p_phi[r] = acc
                    den += f[r] * acc
                for c in range(n):
                    e = -applied[b, i, c]
                    for k in range(N):
                        e += w[c, k] * f[k]
                    error[b, i, c] = e
                    for k in range(N):
                        w[c, k] = w[c, k] - e * (p_phi[k] / den)
                trace = 0.0
                for r in range(N):
                    g = p_phi[r] / den
                    for c in range(N):
                        v = P[r, c] - g * p_phi[c]
                        if forgets:
                            v = v * inv
                        P[r, c] = v
                    trace += P[r, r]
                if forgets and trace > cap:
                    scale = cap / trace
                    for r in range(N):
                        for c in range(N):
                            P[r, c] = P[r, c] * scale

    return step


@dataclass(frozen=True)
class RBFPreset:
    """Gains and network of a preset; tuples are per follower.

    Attributes:
        network: the name of its network in :data:`NETWORKS` (built for n joints).
        k: 1/s. p: N·m/rad. k_z: N·m·s/rad (None: k/2).
        gamma: Γ, learning rate (N·m per unit feature per (rad/s), per s).
        sigma: σ-modification leakage, 1/s per unit Γ.
        learn_limit: rad/s, the z the weight step uses is clipped to ±learn_limit (None:
            not clipped); see :class:`RBFAdaptiveController`.
        anti_windup: skip the weight step of joints whose torque is past the torque limit.
        learning: "gradient" (the paper's update) or "composite" (plus a least-squares
            step on the torque prediction error; see :class:`RBFAdaptiveController`).
        covariance: composite learning's initial covariance P(0) = covariance·I
            (dimensionless, as the features are): the first sample, of ‖φ‖² = 1, moves
            the prediction by covariance / (1 + covariance) of its error.
        forgetting: composite learning's forgetting factor per control step, in (0, 1]
            (1: none; λ forgets with a time constant dt / (1 − λ)).
        clip_estimate: the law uses Ŵᵀφ clipped to the torque limit (per joint): an
            estimate of H the actuators cannot deliver is no estimate of it.
    """

    network: str
    k: tuple[float, ...]
    p: tuple[float, ...]
    gamma: tuple[float, ...]
    sigma: tuple[float, ...]
    k_z: tuple[float, ...] | None = None
    learn_limit: float | None = None
    anti_windup: bool = True
    learning: Learning = "gradient"
    covariance: float = 1000.0
    forgetting: float = 1.0
    clip_estimate: bool = False


# The paper's Table 2 (Case 2), for its 3 followers, with its switched-off network.
_TABLE2 = RBFPreset(
    network="paper",
    k=(50.0, 40.0, 40.0),
    p=(200.0, 200.0, 250.0),
    gamma=(0.002,) * 3,
    sigma=(0.0,) * 3,
    anti_windup=False,
)

PRESETS: dict[str, RBFPreset] = {
    # Table 2, with the paper's network: faithful, and effectively τ = −pξ − (k/2)z.
    # The paper's eq. 37 "k θ̃" leakage is not given a value; σ = 0 (Ŵ stays 0 anyway).
    "paper": _TABLE2,
    # The working network with gains chosen for settling (measured on paper, RMS
    # tracking error over 5–20 s, largest error after 5 s, peak torque; backstepping:
    # 1.9e-7 rad, 6.6e-7 rad, 737 N·m). Table 2's gains with Γ = 500 and the old full grid
    # gave 2.2e-4 rad, 1.2e-3 rad and 928 N·m: the error is the network's residual
    # W*ᵀφ − H, which the adaptation suppresses like an integral action on z of gain
    # Γ‖φ‖², and that loop (M s² + k_z s + Γ‖φ‖²) is underdamped at k_z = 25 (Γ = 1000 chatters
    # at the start, as measured), while a larger k_z with k = 50 raises the torque at
    # t = 0, (p + k·k_z)|ξ(0)| (k_z = 50: 1715 N·m). So k = 10 and p = 100 with k_z = 80
    # keep p + k·k_z = 900 (the first torque below backstepping's) and damp a learning
    # loop 10x faster, Γ = 5000 (8000: 1.6e-4 rad; 12000 breaks the 1 ms loop). The
    # weight step reads z clipped to ±0.1 rad/s (learn_limit): the first second's
    # large z no longer winds Ŵ up (learn_limit 0.5: peak 975 N·m; none: 3153).
    # σ = 5e-5 (leak Γσ = 0.25 1/s) forgets what the network learned on the transient
    # (σ = 0: 1.8e-3 rad, 1e-5: 1.2e-3, 1e-4: 1.1e-4, 1e-3: 7.4e-4 on the joint grid).
    # This preset: 6.6e-5 rad, 5.6e-4 rad, 774 N·m (1.05x backstepping's).
    # The leak trades accuracy for robustness to white torque noise (5 N·m std, the
    # benchmark's condition, max error after 2 s over seeds 0–2): σ = 5e-5 lets Ŵ learn
    # the noise and bursts (0.11–0.46 rad); σ = 2e-4: 0.11 rad, 1.4e-4 rad RMS ideal;
    # σ = 5e-4: 0.7–1.2e-3 rad with noise but 2.2e-4 rad RMS ideal.
    "working": RBFPreset(
        network="working",
        k=(10.0,) * 3,
        p=(100.0,) * 3,
        gamma=(5000.0,) * 3,
        sigma=(5e-5,) * 3,
        k_z=(80.0,) * 3,
        learn_limit=0.1,
    ),
    # The "rl" scenario (10 ms hold, |τ| ≤ 50 N·m), on the full grid (full_grid_network;
    # the Table 2 gains with Γ = 500 as the first working preset had them). Those gains
    # break there: the own-velocity feedback k_z/λmin(M)·dt is 25/0.129·0.01 = 1.9
    # (λmin(M) = 0.129 kg·m²), past the limit of 1 the hold compensation leaves, and
    # Γ = 500 integrates z so fast that Ŵ winds up against the torque limit (97% of
    # steps clip already at Γ = 100 with k_z = 5, measured). k_z = 6 brings that ratio to
    # 6/0.129·0.01 = 0.47. k = 20
    # and p = 60 make the position stiffness (p + k_z·k)·d_i ≈ 270 N·m/rad for follower 3 (d = 1.5), so
    # stiffness/λmin·dt² = 0.21 (ω·dt ≈ 0.46), and hold the arms while Ŵ is still 0.
    # Measured on 5 random starts (RMS tracking over 5–10 s; one gain changed at a time):
    # this preset 0.034 rad; Γ = 0 (no learning) 0.35; Γ = 10, 15: 0.031, 0.025 but
    # more clipping (15%, 17% of steps against 13%); Γ = 30 breaks (0.32, 62% clip), so
    # Γ = 7 keeps a 4x margin and learns within the first 4 s. k = 10, 30: 0.045, 0.14;
    # k_z = 4, 8: 0.069, 0.030. σ = 0.02 (leak Γσ = 0.14 1/s) bounds Ŵ after the
    # saturated first seconds; σ = 0.01 is equivalent (0.036; 0.15 against 0.17 rad
    # with the masses 30% off). It plateaus at 0.03 rad (seeds 0–3, 5–10 s and 25–30 s
    # alike: a residual, not slow learning), the same without the torque limit, while
    # the working preset on this scenario at a 1 ms hold without the limit reaches
    # 3–8e-5 rad: the 10 ms hold caps k_z (k_z·dt/λmin(M) < 1) and with it the learning
    # loop's gain; with the 50 N·m limit the working gains saturate (99.6% of steps).
    # The working network here: 0.32 rad at these gains (its smaller ‖φ‖² per unit Γ;
    # Γ = 100: 0.77), and learn_limit = 0.1 drops this preset to 0.33.
    # Anti-windup off: on here it costs seed 0 (0.10 against 0.03 rad).
    # Kept to compare with "rl", which replaces this gradient law by composite learning.
    "rl-gradient": RBFPreset(
        network="full",
        k=(20.0,) * 3,
        p=(60.0,) * 3,
        gamma=(7.0,) * 3,
        sigma=(0.02,) * 3,
        k_z=(6.0,) * 3,
        anti_windup=False,
    ),
    # The "rl" scenario with composite learning (see RBFAdaptiveController) on the
    # structured network: Ŵ learns from the torque identity of each 10 ms hold, an
    # estimator whose step the control period does not cap. Measured over 16 random
    # starts (seed 0, RMS tracking over 5–10 s; backstepping with gains="rl": 5.6e-5
    # rad): this preset 4.7e-5 rad (max 6.1e-5), 1.4% of steps clipped, all in the first
    # second (4.4e-5 without clip_estimate; the figures below are without it). On the
    # working network 0.31 rad: its Gaussian grid over α̇ does not extrapolate from the
    # measured q̈ to the law's α̇, where the structured features are linear in α̇ as H
    # is. The gradient term is off (Γ = 0): on these features, whose α̇ and q̇α products
    # reach 20 and more in the first second, Γ = 0.1 already diverges in 4 of the 16
    # starts. P(0) = 1000·I (100: 1.1e-4 rad); λ = 0.999
    # forgets over dt/(1 − λ) = 10 s (λ = 1: 4.5e-5). k = 25, p = 80 passes the
    # sampled-data limit (0.12 rad, 82% clipped); k_z = 8: 3.8e-5 with more clipping.
    # clip_estimate: under white torque noise of 5 N·m std (not in τ_a, so the fit sees
    # it as noise) the early fit, with fewer samples than its 175 weights, wound Ŵ up to
    # |Ŵ| ≈ 2000 (30 without noise) and 7 of 16 starts diverged; with Ŵᵀφ clipped to the
    # 50 N·m limit none does (1.7e-2 rad, backstepping 1.6e-2) and the noise-free result
    # moves from 4.4e-5 to 4.7e-5 rad. Normalising the regression instead (φ/√(1+‖φ‖²))
    # still lost 1 of 16.
    "rl": RBFPreset(
        network="structured",
        k=(20.0,) * 3,
        p=(60.0,) * 3,
        gamma=(0.0,) * 3,
        sigma=(0.0,) * 3,
        k_z=(6.0,) * 3,
        anti_windup=False,
        learning="composite",
        covariance=1000.0,
        forgetting=0.999,
        clip_estimate=True,
    ),
}


@dataclass(frozen=True)
class CompositeState:
    """Composite learning's memory of the last hold period, for B envs.

    Attributes:
        cov: the least-squares covariance P, (B, m, N, N), dimensionless.
        q, qd: own joint angles (rad) and velocities (rad/s) at the last sample, (B, m, n).
        sent: the torque sent for the period that followed it, (B, m, n), N·m (after
            the hold compensation; None until the wrapper has sent one).
        has_sample: (B,) True where the last sample belongs to this episode.
        error: the last prediction error Ŵᵀφ(x̄) − τ_applied, (B, m, n), N·m.
    """

    cov: FloatArray
    q: FloatArray
    qd: FloatArray
    sent: FloatArray | None
    has_sample: NDArray[np.bool_]
    error: FloatArray


@dataclass(frozen=True)
class RBFState:
    """The adaptive law's own state for B envs.

    Attributes:
        W: Ŵ stored as (B, m, n, N), N·m per unit feature, so the long feature axis is
            the contiguous inner loop (numpy loops over a length-2 inner axis are ~10x
            slower); :attr:`weights` is the (B, m, N, n) view.
        estimate: Ŵᵀφ at the last control step, (B, m, n), N·m (zero at the start).
    """

    W: FloatArray
    estimate: FloatArray
    composite: CompositeState | None = None

    @property
    def weights(self) -> FloatArray:
        """Ŵ, (B, m, N, n): a view of :attr:`W`."""
        return self.W.transpose(0, 1, 3, 2)


class RBFAdaptiveController(Controller):
    """Model-free adaptive law with per-env, per-follower RBF weights Ŵ (B, m, N, n).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        preset: "working" (default, learns; see PRESETS), "paper" (Table 2, network
            off), "rl" (composite learning on the structured network, for the rl
            scenario's 100 Hz hold) or "rl-gradient" (the gradient law there).
        variant: "neighbour" (default; ξ_i, neighbour-only) or "paper" (e_i = q_i − q0;
            needs q0 at every follower).
        network: replaces the preset's RBFNetwork (an RBFNetwork or a :data:`NETWORKS` name).
        learn_limit: rad/s, clips the z of the weight step (not of the feedback) to
            ±learn_limit, so a large transient error cannot wind the weights up; None
            keeps the preset's.
        anti_windup: with a torque limit in the specs, a joint whose torque (computed
            with the last step's Ŵᵀφ) is past it takes no weight step (conditional
            integration); None keeps the preset's.
        k, p, k_z, gamma, sigma: override the preset's per-follower gains (scalar or
            one per follower); gamma = 0 switches learning off.
        gamma_joint: per-joint multipliers of Γ in the weight step of each joint's
            output column (n entries > 0; None: all 1): the learning loop of joint c,
            M_cc s² + k_z s + Γ·gamma_joint[c]·‖φ‖², is sampled at dt, so a heavy joint
            takes a larger Γ than the light wrist that bounds the common one. The leak
            Γσ stays per follower.
        hold_compensation: extrapolate the torque over the zero-order hold
            (:mod:`agents.base`).
        learning: "gradient" (the paper's update above) or "composite": before each
            control step, also a recursive least-squares step on how well Ŵ predicts
            the torque of the hold period just ended (below); None keeps the preset's.
        covariance, forgetting: composite learning's P(0) = covariance·I and forgetting
            factor λ per step (see :class:`RBFPreset`); None keeps the preset's.
        clip_estimate: use Ŵᵀφ clipped to the specs' torque limit (see
            :class:`RBFPreset`); None keeps the preset's.

    Composite learning. The gradient update learns only through z, a loop closed
    through the arm whose gain the control period caps (see PRESETS["rl-gradient"]).
    But the arm's own dynamics give a direct measurement: over the hold period
    [t_{k−1}, t_k] the torque τ_a (the sent torque, clipped to the spec's limit) is
    constant, and H(q, q̇, α = q̇, α̇ = q̈) = M q̈ + C q̇ + g = τ_a, so with the midpoints
    q̄, q̄̇ and the mean acceleration ā = (q̇_k − q̇_{k−1}) / dt (all from the follower's
    own observations; no model) the prediction error ε = Ŵᵀφ(q̄, q̄̇, q̄̇, ā) − τ_a is
    O(dt²) away from the network's error on H. Recursive least squares on ε
    (per follower, shared by its n outputs):

        g = P φ / (λ + φᵀ P φ),   Ŵ_c ← Ŵ_c − g ε_c,   P ← (P − g φᵀ P) / λ

    with trace(P) kept at most its start value (so λ < 1 cannot wind P up when the
    motion excites few directions). It is an estimator, not a loop through the arm,
    so its step is stable at any control period. The network must read only q, q̇,
    α, α̇ (the prediction puts q̄̇ and ā in α's and α̇'s places); it needs q̇ measured
    without delay, and costs B·m·N² numbers of memory (refused above 4 GiB). This is
    the composite adaptation of Slotine & Li (1989) with a least-squares estimator,
    on a sampled torque identity instead of their filtered one.

    Attributes:
        initial_weights: Ŵ(0), (1, m, N, n) broadcast over envs, or (B, m, N, n) once
            loaded (:meth:`load_weights`); zeros unless loaded.
    """

    def __init__(
        self,
        specs: SpecsLike,
        preset: str = "working",
        variant: Variant = "neighbour",
        network: RBFNetwork | str | None = None,
        k: ArrayLike | None = None,
        p: ArrayLike | None = None,
        k_z: ArrayLike | None = None,
        gamma: ArrayLike | None = None,
        sigma: ArrayLike | None = None,
        learn_limit: float | None = None,
        anti_windup: bool | None = None,
        hold_compensation: bool = True,
        gamma_joint: ArrayLike | None = None,
        learning: Learning | None = None,
        covariance: float | None = None,
        forgetting: float | None = None,
        clip_estimate: bool | None = None,
    ) -> None:
        super().__init__(specs, hold_compensation)
        pre = named_preset(PRESETS, preset, "RBF")
        if variant not in ("neighbour", "paper"):
            raise ValueError(f"variant must be 'neighbour' or 'paper', got {variant!r}")
        m = self.m
        self.preset, self.variant = preset, variant
        self.network = _network(pre.network if network is None else network, self.n)
        self.k = preset_gain(pre.k, k, m, "k")
        self.p = preset_gain(pre.p, p, m, "p")
        self.k_z = damping_gain(self.k, pre.k_z, k is not None, k_z)
        self.gamma = preset_gain(pre.gamma, gamma, m, "gamma", allow_zero=True)
        self.sigma = preset_gain(pre.sigma, sigma, m, "sigma", allow_zero=True)
        limit = pre.learn_limit if learn_limit is None else learn_limit
        if limit is not None and not (isinstance(limit, (int, float)) and limit > 0 and math.isfinite(limit)):
            raise ValueError(f"learn_limit must be a finite number > 0 (rad/s) or None, got {limit!r}")
        self.learn_limit = None if limit is None else float(limit)
        everyone = range(m)
        pinned = [s.index for s in self.specs if s.pinning_gain > 0]
        needs_q0 = variant == "paper" or "leader_q" in self.network.inputs
        require_leader_signals(
            self.specs,
            {"leader_q": everyone if needs_q0 else pinned, "leader_qd": everyone, "leader_qdd": everyone},
            f"RBFAdaptiveController(preset={preset!r}, variant={variant!r})",
        )
        self.initial_weights = np.zeros((1, m, self.network.num_features, self.n))
        # one explicit-Euler step of dŴ/dt = −Γ(φ zᵀ + σŴ) per control period
        step = self.dt * self.gamma  # (m,)
        scale = np.ones(self.n) if gamma_joint is None else np.asarray(gamma_joint, dtype=float).reshape(-1)
        if scale.shape != (self.n,) or not np.all(np.isfinite(scale) & (scale > 0)):
            raise ValueError(
                f"gamma_joint must be {self.n} finite multipliers > 0 (one per joint), got {gamma_joint!r}"
            )
        self.gamma_joint = scale
        self._step_size, self._leak = step[:, None] * scale, 1.0 - step * self.sigma  # (m, n), (m,)
        self._factors = (bool(np.any(self.sigma > 0)), bool(np.any(step > 0)))
        self.learning = pre.learning if learning is None else learning
        self.covariance = float(pre.covariance if covariance is None else covariance)
        self.forgetting = float(pre.forgetting if forgetting is None else forgetting)
        if self.learning not in ("gradient", "composite"):
            raise ValueError(f"learning must be 'gradient' or 'composite', got {self.learning!r}")
        if not (math.isfinite(self.covariance) and self.covariance > 0):
            raise ValueError(f"covariance must be a finite number > 0, got {covariance!r}")
        if not (0.0 < self.forgetting <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1] (1: no forgetting), got {forgetting!r}")
        if self.learning == "composite":
            other = [name for name in self.network.inputs if name not in _PREDICTION_INPUTS]
            if other:
                raise ValueError(
                    f"composite learning predicts the torque from q, q̇, α, α̇ only; the network also "
                    f"reads {other}: use a network of those inputs (e.g. network='structured')"
                )
        self._applied_limit = _torque_bounds(self.specs)  # (m, n), N·m: what the env clips to
        self.clip_estimate = bool(pre.clip_estimate if clip_estimate is None else clip_estimate)
        compiled = kernels.available()
        self.backend = "numba" if compiled else "numpy"
        self._errors = LocalErrorsLaw(self.layout, compiled)
        self.anti_windup = pre.anti_windup if anti_windup is None else bool(anti_windup)
        off = not self.anti_windup or any(sp.torque_limit is None for sp in self.specs)
        self._limit = None if off else self._applied_limit  # (m, n), N·m per joint

    # ------------------------------------------------------------------ law

    def inputs(self, obs: FloatArray) -> tuple[FloatArray, LocalErrors, FloatArray]:
        """(x (B, m, d), local errors, z (B, m, n)) for observations (B, m, obs_dim)."""
        err = self._errors(obs)
        alpha, alpha_dot, z = virtual_control(err, self.k)
        signal = {
            "q": err.q,
            "qd": err.qd,
            "alpha": alpha,
            "alpha_dot": alpha_dot,
            "leader_q": views(self.layout, obs, "leader_q")[0],
            "leader_qd": err.leader_qd,
        }
        x = np.concatenate([signal[name] for name in self.network.inputs], axis=-1)
        return x, err, z

    def _law(self, law_state: RBFState, obs: FloatArray, reuse: bool) -> tuple[RBFState, FloatArray]:
        x, err, z = self.inputs(obs)
        W = law_state.W if reuse else law_state.W.copy()  # (B, m, n, N), the largest array here
        composite = law_state.composite
        if composite is not None:  # first learn from the hold period just ended
            composite = self._least_squares_step(composite, W, err.q, err.qd, reuse)
        # the weights step after the torque used Ŵ_k, with φ and z sampled at t_k
        learn_z = z if self.learn_limit is None else np.clip(z, -self.learn_limit, self.learn_limit)
        sz = self._step_size * learn_z
        if self.variant == "neighbour":
            coupling = err.xi
        else:
            coupling = err.q - views(self.layout, obs, "leader_q")[0]
        if self._limit is not None:
            # anti-windup: a joint whose torque, with the last step's Ŵᵀφ, is past the
            # limit does not learn this step (the clipped torque is not what Ŵ acts through)
            guess = feedback(law_state.estimate, coupling, z, self.p[:, None], self.k_z[:, None], False)
            sz = np.where(np.abs(guess) > self._limit, 0.0, sz)
        compiled = self.backend == "numba"
        # Ŵᵀφ (B, m, n), N·m
        estimate = law_step(self.network, W, self._leak, sz, x, self._factors, compiled)
        used = estimate
        if self.clip_estimate:
            used = np.clip(estimate, -self._applied_limit, self._applied_limit)
        tau = feedback(used, coupling, z, self.p[:, None], self.k_z[:, None], False)
        return RBFState(W, estimate, composite), tau

    def _least_squares_step(
        self, st: CompositeState, W: FloatArray, q: FloatArray, qd: FloatArray, reuse: bool
    ) -> CompositeState:
        """Composite learning's step on the hold period from the last sample to (q, q̇)
        (B, m, n): Ŵ (B, m, n, N) in place, the next CompositeState returned."""
        cov = st.cov if reuse else st.cov.copy()
        has = st.has_sample if st.sent is not None else np.zeros_like(st.has_sample)
        error = np.zeros_like(q)
        if has.any():
            mid_qd = 0.5 * (st.qd + qd)
            signal = {
                "q": 0.5 * (st.q + q),
                "qd": mid_qd,
                "alpha": mid_qd,
                "alpha_dot": (qd - st.qd) / self.dt,
            }
            phi = self.network.features(
                np.concatenate([signal[name] for name in self.network.inputs], axis=-1)
            )
            assert st.sent is not None
            applied = np.clip(st.sent, -self._applied_limit, self._applied_limit)
            cap = self.covariance * cov.shape[-1]  # trace(P) at most its start value N·P(0)
            compiled = self.backend == "numba"
            error = least_squares_step(cov, W, phi, applied, has, self.forgetting, cap, compiled)
        return CompositeState(cov, q.copy(), qd.copy(), None, np.ones_like(st.has_sample), error)

    def _step(self, state: State, obs: NDArray[np.floating], reuse: bool) -> tuple[State, FloatArray]:
        new, sent = super()._step(state, obs, reuse)
        law = new.law
        if law.composite is None:
            return new, sent
        # composite learning pairs the next sample with the torque actually sent
        return replace(new, law=replace(law, composite=replace(law.composite, sent=sent))), sent

    # ------------------------------------------------------------------ state

    def _init_law_state(self, num_envs: int) -> RBFState:
        init = self.initial_weights  # (1, m, N, n) or (B, m, N, n)
        if len(init) not in (1, num_envs):
            raise ValueError(
                f"the loaded weights are for {len(init)} envs, not {num_envs}: load them again with num_envs"
            )
        W = np.ascontiguousarray(np.broadcast_to(init, (num_envs, *init.shape[1:])).transpose(0, 1, 3, 2))
        return RBFState(W, np.zeros((num_envs, self.m, self.n)), self._init_composite(num_envs))

    def _init_composite(self, num_envs: int) -> CompositeState | None:
        if self.learning != "composite":
            return None
        N, B, m, n = self.network.num_features, num_envs, self.m, self.n
        need = B * m * N * N * 8
        if need > MAX_COVARIANCE_BYTES:
            raise ValueError(
                f"composite learning keeps an N×N covariance per follower: {B} envs × {m} followers × "
                f"{N}² features × 8 bytes = {need / 2**30:.1f} GiB "
                f"(limit {MAX_COVARIANCE_BYTES / 2**30:.0f} GiB); "
                f"run fewer envs at once or use a smaller network"
            )
        cov = np.zeros((B, m, N, N))
        cov[..., np.arange(N), np.arange(N)] = self.covariance
        zeros = np.zeros((B, m, n))
        return CompositeState(cov, zeros, zeros.copy(), None, np.zeros(B, dtype=bool), zeros.copy())

    def _reset_law_state(self, law_state: RBFState, mask: NDArray[np.bool_], reuse: bool) -> RBFState:
        if not reuse:
            law_state = RBFState(law_state.W.copy(), law_state.estimate.copy(), law_state.composite)
        init = self.initial_weights
        law_state.weights[mask] = init[0] if len(init) == 1 else init[mask]  # writes through
        law_state.estimate[mask] = 0.0
        c = law_state.composite
        if c is None:
            return law_state
        if not reuse:
            c = CompositeState(c.cov.copy(), c.q, c.qd, c.sent, c.has_sample.copy(), c.error.copy())
        N = c.cov.shape[-1]
        c.cov[mask] = 0.0
        c.cov[mask, :, np.arange(N), np.arange(N)] = self.covariance
        c.has_sample[mask] = False
        c.error[mask] = 0.0
        return replace(law_state, composite=c)

    @property
    def weights(self) -> FloatArray:
        """Ŵ of the wrapper's state, (B, m, N, n), N·m per unit feature: a writable view."""
        return self._law_state().weights

    @property
    def estimate(self) -> FloatArray:
        """Ŵᵀφ of the wrapper's last step, (B, m, n), N·m (zero before the first)."""
        return self._law_state().estimate

    def _law_state(self) -> RBFState:
        if self.state is None:  # no envs yet: empty arrays, as a state of B = 0
            N = self.network.num_features
            return RBFState(np.zeros((0, self.m, self.n, N)), np.zeros((0, self.m, self.n)))
        return self.state.law

    def signals_of(self, state: Any) -> dict[str, FloatArray]:
        """Recorded by the runner before each step.

        "weight_norm": the Frobenius norm ‖Ŵ_i‖ of the weights the next step uses,
        (B, m), N·m; "estimate": the network's torque Ŵᵀφ(x_i) of the last step,
        (B, m, n), N·m (zero before the first step).
        """
        law = self._law_state() if state is None else state.law
        out = {
            "weight_norm": np.sqrt(np.einsum("bmnk,bmnk->bm", law.W, law.W)),
            "estimate": law.estimate.copy(),
        }
        if law.composite is not None:  # N·m, zero where no period has been learned from yet
            out["prediction_error"] = np.sqrt(
                np.einsum("bmn,bmn->bm", law.composite.error, law.composite.error)
            )
        return out

    def lyapunov_gains(self) -> tuple[FloatArray, FloatArray]:
        return self.k, self.p

    def config(self) -> dict[str, Any]:
        return {
            **super().config(),
            "preset": self.preset,
            "variant": self.variant,
            "k": self.k.tolist(),
            "p": self.p.tolist(),
            "k_z": self.k_z.tolist(),
            "gamma": self.gamma.tolist(),
            "gamma_joint": self.gamma_joint.tolist(),
            "sigma": self.sigma.tolist(),
            "learn_limit": self.learn_limit,
            "anti_windup": self.anti_windup,
            "learning": self.learning,
            "clip_estimate": self.clip_estimate,
            **(
                {"covariance": self.covariance, "forgetting": self.forgetting}
                if self.learning == "composite"
                else {}
            ),
            "network": self.network.describe(),
        }

    # ------------------------------------------------------------------ persistence

    def save_weights(self, path: str | os.PathLike[str]) -> Path:
        """Write the current Ŵ (B, m, N, n) and the network it belongs to to an .npz,
        atomically (temporary file + rename). Refuses to overwrite an existing file."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        if path.exists():
            raise FileExistsError(f"{path} exists; choose a new file name (weights are never overwritten)")
        if self.num_envs is None:
            raise RuntimeError("no weights yet: run the controller (or reset(num_envs=B)) first")
        arrays = {"weights": self.weights, "network": np.array(self.network.signature())}
        write_atomic(path, lambda f: np.savez(f, **arrays))
        return path

    def load_weights(self, path: str | os.PathLike[str], num_envs: int | None = None) -> None:
        """Restore Ŵ from :meth:`save_weights`; it becomes Ŵ(0) for later resets.

        Args:
            path: the .npz file.
            num_envs: B to run with; weights saved from one env are copied to all B.
        """
        try:
            with open(Path(path), "rb") as fh, np.load(fh, allow_pickle=False) as data:
                W, signature = data["weights"], str(data["network"])
        except (
            OSError,
            ValueError,
            KeyError,
            EOFError,
            zipfile.BadZipFile,
        ) as exc:  # truncated, foreign, a key missing
            raise ValueError(f"{path} is not an RBF weight file ({type(exc).__name__}: {exc})") from None
        if W.ndim != 4 or not np.all(np.isfinite(W)):
            raise ValueError(f"{path} holds weights that are not a finite (B, m, N, n) array; refusing them")
        net = self.network
        if signature != net.signature():
            saved = json.loads(signature) if signature.startswith("{") else {}
            raise ValueError(
                f"{path} holds weights of a different network (inputs {saved.get('inputs')}, "
                f"{W.shape[2]} features); build the controller with the network they were learned with"
            )
        if W.shape[1:] != (self.m, net.num_features, self.n):
            raise ValueError(
                f"{path} holds weights for {W.shape[1]} followers and {W.shape[3]} joints, "
                f"this controller has {self.m} and {self.n}"
            )
        B = W.shape[0] if num_envs is None else num_envs
        if W.shape[0] not in (1, B):
            raise ValueError(f"{path} holds weights of {W.shape[0]} envs; cannot spread them over {B}")
        self.initial_weights = W.copy()
        self.reset(num_envs=B)


_PREDICTION_INPUTS = ("q", "qd", "alpha", "alpha_dot")


def _torque_bounds(specs: Sequence[Any]) -> FloatArray:
    """|τ| bounds per follower and joint, (m, n), N·m (inf where unlimited), from the
    specs' per-joint ``torque_limit``."""
    rows = [np.full(sp.n_dof, np.inf) if sp.torque_limit is None else sp.torque_limit for sp in specs]
    return np.array(rows, dtype=float)


def _network(network: RBFNetwork | str, n: int) -> RBFNetwork:
    """``network``, or the :data:`NETWORKS` preset of that name built for n joints,
    checked against n."""
    if isinstance(network, str):
        if network not in NETWORKS:
            raise ValueError(f"unknown RBF network {network!r}; networks are {sorted(NETWORKS)}")
        network = NETWORKS[network](n)
    if not isinstance(network, RBFNetwork):
        raise TypeError(f"network must be an RBFNetwork, got {type(network).__name__}")
    if network.n != n:
        raise ValueError(f"the network is built for n = {network.n} joints, the robots have {n}")
    return network
