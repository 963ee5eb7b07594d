"""Gaussian RBF networks for the adaptive law (:mod:`sync_env.agents.rbf`): their structure, the
builders of the presets' networks, and the pass that evaluates Ŵᵀφ and steps Ŵ.

Network structure (:class:`RBFNetwork`): the features are the concatenation of
blocks, each a Cartesian grid of Gaussians over some of the input dimensions (a
:class:`GridBlock`, optionally times some inputs themselves, its linear dimensions). A
grid Gaussian is a product of one factor per dimension, exp(−½((x_d − a_d,p)/s_d)²), so
a block of P_1·…·P_k centres costs P_1 + … + P_k exponentials and the outer product of
the factor vectors, not an exp per centre. Factors below ``floor`` are set to 0, so
only the patch of centres whose factors all pass (a box around x on the grid) is
active: the compiled path reads and updates only those weights (and, with σ > 0,
leaks every weight). How the size grows with the n joints: a full grid over the
inputs' n·len(inputs) dimensions has Π P_d = (Π_input P)^n centres; ``structure=
"joint"`` gives one block per joint c over (input_1,c, input_2,c, …), n·Π_input P
centres; ``"additive"`` one block per dimension, n·Σ_input P. Ŵ has n outputs per
centre, so a joint-structured network has n²·Π_input P weights per follower.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sync_env.agents import kernels

if TYPE_CHECKING:
    from sync_env.scenario import Scenario

FloatArray = NDArray[np.float64]
Structure = Literal["full", "joint", "additive", "joint+additive"]
MAX_FEATURES = 200_000  # per follower; Ŵ has n times as many weights per env

# input signals the network may read, each n-dimensional; "alpha"/"alpha_dot" are the
# locally computed virtual control α_i and its rate α̇_i (docs/theory/index.md §Error signals)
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
    some inputs themselves:

        φ_(p_1…p_k)(x) = Π_t f_t(x)
        f_t = exp(−½ ((x_dims[t] − axes[t][p_t]) / widths[t])²)    a Gaussian dimension
        f_t = (x_dims[t] − axes[t][0]) / widths[t]                 a ``linear`` one (one point)

    flattened in row-major order (the last dimension fastest), P_1·…·P_k features.
    Linear dimensions let a network be linear in an input where the function is (H is
    linear in α̇ and bilinear in (q̇, α): :func:`structured_network`).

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
    |q̇| ≤ 2 rad/s (n = 2): the network is switched off in practice (docs/theory/index.md
    §RBF adaptive law: φ ≈ 1e-259). No floor, so the features keep those values."""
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


# the networks a scenario's leader places, by name (sync_env.baselines.reproduce's robot rows, a
# benchmark suite's network = "leader-structured"): the Gaussian grid or the structured one
LEADER_NETWORKS: dict[str, Callable[..., RBFNetwork]] = {
    "leader": leader_network,
    "leader-structured": leader_structured_network,
}


def leader_region_network(scenario: Scenario, kind: str = "leader") -> RBFNetwork:
    """Network ``kind`` (a key of :data:`LEADER_NETWORKS`) placed on ``scenario``'s
    leader: its extremes of q0 (rad), |q̇0| (rad/s) and |q̈0| (rad/s²) per joint over the
    scenario's horizon, sampled every 10 ms."""
    if kind not in LEADER_NETWORKS:
        raise ValueError(
            f"unknown leader-placed RBF network {kind!r}; choose one of {sorted(LEADER_NETWORKS)}"
        )
    q, qd, qdd = scenario.leader.evaluate(np.arange(0.0, scenario.horizon + 1e-9, 0.01))
    return LEADER_NETWORKS[kind](q.min(0), q.max(0), np.abs(qd).max(0), np.abs(qdd).max(0))


def ur5_network(n: int = 6) -> RBFNetwork:
    """:func:`leader_structured_network` placed on the ``ur5`` scenario preset's leader over
    its 10 s (:func:`leader_region_network`; 126 features): the network of the RBF
    preset "ur5", which builds it without the run's scenario. Needs the ``urdf`` extra,
    as the scenario does. ``n`` must be the UR5's 6 joints."""
    from sync_env.scenario import make_scenario

    if n != 6:
        raise ValueError(f"the ur5 network is for the UR5's 6 joints, not n = {n}")
    return leader_region_network(make_scenario("ur5"), "leader-structured")


# the network presets by name (RBFPreset.network, RBFAdaptiveController(network=...))
NETWORKS: dict[str, Callable[[int], RBFNetwork]] = {
    "paper": paper_network,
    "working": working_network,
    "full": full_grid_network,
    "structured": structured_network,
    "ur5": ur5_network,
}


def patch_loop(leaks: bool, learns: bool) -> Callable[..., None]:
    """Compiled (see :mod:`sync_env.agents.kernels`): ``step(W, leak, sz, fac, meta..., est)``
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
