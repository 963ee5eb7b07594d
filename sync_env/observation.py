"""The one observation layout, and the pure function that fills it.

Follower i observes only itself, its graph neighbours and what the leader broadcasts
to it. Every agent's vector has the same layout (so one policy can be shared). Its
neighbour block has one of two forms (``Scenario.neighbour_obs``): ``"padded"`` (the
default), one slot per neighbour, padded to the graph's maximum degree K and masked;
or ``"aggregated"``, the weighted sums the distributed laws need, of a fixed size
whatever the degree (see the second table below).

Fields, in order (n joints, K neighbour slots), padded mode:

========================  =========  ======================================================
name                      shape      meaning
========================  =========  ======================================================
own_q                     (n,)       own joint angles q_i, rad
own_qd                    (n,)       own joint velocities q̇_i, rad/s
leader_q                  (n,)       leader position q0, rad (0 unless received)
leader_qd                 (n,)       leader velocity q̇0, rad/s (0 unless broadcast)
leader_qdd                (n,)       leader acceleration q̈0, rad/s² (0 unless broadcast)
leader_mask               (3,)       1 where leader_q / leader_qd / leader_qdd are received
leader_gain               (1,)       own pinning gain b_i
nbr_q                     (K, n)     neighbour joint angles q_j, rad
nbr_qd                    (K, n)     neighbour joint velocities q̇_j, rad/s
nbr_weight                (K,)       link weights a_ij
nbr_mask                  (K,)       1 for a real neighbour slot, 0 for padding
========================  =========  ======================================================

With packet loss on (``ObservationLayout(stale_flags=True)``) two fields follow:

========================  =========  ======================================================
leader_stale              (1,)       1 when the leader fields are a held, stale packet
nbr_stale                 (K,)       1 when slot k holds a held, stale packet
========================  =========  ======================================================

With learning features on (``Scenario(learning_features=True)``, on in the ``rl``
preset) these follow, computed from the fields above, so from what the agent itself
observes (they add no information, only a form a network learns from easily). Fixed
scales, no running normalisation needed; each lies within about [−1, 1] in normal
operation. ``symlog(x) = sign(x)·log(1 + |x|/ε)/log(1 + X/ε)`` resolves every decade
of a small error, with (ε, X) given beside it:

========================  =========  ======================================================
feat_sin_q, feat_cos_q    (n,)       sin q_i, cos q_i
feat_qd                   (n,)       q̇_i / 10 rad/s
feat_xi                   (n,)       ξ_i = Σ_j a_ij (q_i − q_j) + b_i (q_i − q0), over 1 rad
feat_xi_log               (n,)       symlog(ξ_i), (ε, X) = (1e-4, π) rad
feat_xi_rate              (n,)       ξ̇_i = Σ_j a_ij (q̇_i − q̇_j) + b_i (q̇_i − q̇0), over 10 rad/s
feat_xi_rate_log          (n,)       symlog(ξ̇_i), (ε, X) = (1e-3, 10π) rad/s
feat_e                    (n,)       e_i = q_i − q0 over 1 rad, where q0 is received (else 0)
feat_e_log                (n,)       symlog(e_i), (ε, X) = (1e-4, π) rad
feat_leader_qd            (n,)       q̇0 / 10 rad/s (0 unless received)
feat_leader_qdd           (n,)       q̈0 / 10 rad/s² (0 unless received)
========================  =========  ======================================================

ξ_i and ξ̇_i use the leader terms only where the follower receives them (b_i q0 needs
q0, b_i q̇0 needs q̇0), as the analytic laws do.

Aggregated mode (``ObservationLayout(aggregated=True)``, ``neighbour_obs="aggregated"``):
the fields up to ``leader_gain`` as above, then four fields in place of the K slots,
summed over follower i's neighbours j (the links a_ij > 0 of the graph in force);
stale flags and learning features follow as in the padded mode:

========================  =========  ======================================================
nbr_q_sum                 (n,)       Σ_j a_ij q_j, rad
nbr_qd_sum                (n,)       Σ_j a_ij q̇_j, rad/s
nbr_degree                (1,)       weighted degree d_i = Σ_j a_ij
nbr_count                 (1,)       number of neighbours |N_i|
========================  =========  ======================================================

so that ξ_i = d_i q_i − Σ_j a_ij q_j + b_i (q_i − q0). Each sum is over what follower
i received (noisy, delayed or held data when those options are on). With packet loss
on, ``leader_stale`` (1,) as above and ``nbr_stale_count`` follow:

========================  =========  ======================================================
nbr_stale_count           (1,)       how many of the summed neighbour packets are held, stale
========================  =========  ======================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from sync_env.arrays import ObsArray
from sync_env.fastmath import log1p
from sync_env.robot import sincos

LEADER_MASK_FIELDS = ("leader_q", "leader_qd", "leader_qdd")

FEATURE_FIELDS = (
    "feat_sin_q", "feat_cos_q", "feat_qd", "feat_xi", "feat_xi_log", "feat_xi_rate",
    "feat_xi_rate_log", "feat_e", "feat_e_log", "feat_leader_qd", "feat_leader_qdd",
)  # fmt: skip
"""The learning-feature fields, each (n,), in layout order."""

ANGLE_SCALE = 1.0  # rad
SPEED_SCALE = 10.0  # rad/s
ACCEL_SCALE = 10.0  # rad/s²
ANGLE_LOG = (1e-4, np.pi)  # (ε, X) of symlog for angle errors, rad
SPEED_LOG = (1e-3, 10 * np.pi)  # (ε, X) of symlog for rate errors, rad/s


def symlog(x, floor, log_norm):  # type: ignore[no-untyped-def]
    """sign(x)·log(1 + |x|/ε)/log(1 + X/ε), ``log_norm`` = log(1 + X/ε): ±1 at |x| = X,
    log-linear between ε and X. Elementwise on scalars or arrays (numpy and the
    compiled feature kernel share it, and the branch-free
    :func:`sync_env.fastmath.log1p`, so both give the same bits)."""
    # + 0.0: one sign of zero on both backends (numba's np.sign(-0.0) is -0.0, numpy's +0.0)
    return np.sign(x) * (log1p(np.abs(x) / floor) / log_norm) + 0.0


def log_norm(scale: tuple[float, float]) -> float:
    """log(1 + X/ε) of a symlog scale (ε, X)."""
    return math.log1p(scale[1] / scale[0])


@dataclass(frozen=True)
class ObservationLayout:
    """Named slices into an agent's flat observation vector.

    >>> layout = ObservationLayout(n_dof=2, max_degree=2)
    >>> layout.dim
    26
    >>> layout.shape("nbr_q")
    (2, 2)
    >>> ObservationLayout(n_dof=2, max_degree=999, aggregated=True).dim
    17
    """

    n_dof: int
    max_degree: int  # K, the graph's maximum degree (the aggregated layout's bounds use it)
    stale_flags: bool = False  # packet loss on: add leader_stale and nbr_stale (nbr_stale_count)
    features: bool = False  # add the learning features (FEATURE_FIELDS)
    aggregated: bool = False  # neighbour sums (AGGREGATED_FIELDS) in place of the K slots
    extra: tuple[tuple[str, int, float], ...] = ()  # a task's entries: (name, size, |value| bound)

    @cached_property
    def fields(self) -> dict[str, tuple[slice, tuple[int, ...]]]:
        n, K = self.n_dof, self.max_degree
        shapes: list[tuple[str, tuple[int, ...]]] = [
            ("own_q", (n,)),
            ("own_qd", (n,)),
            ("leader_q", (n,)),
            ("leader_qd", (n,)),
            ("leader_qdd", (n,)),
            ("leader_mask", (3,)),
            ("leader_gain", (1,)),
        ]
        if self.aggregated:
            shapes += [("nbr_q_sum", (n,)), ("nbr_qd_sum", (n,)), ("nbr_degree", (1,)), ("nbr_count", (1,))]
        else:
            shapes += [("nbr_q", (K, n)), ("nbr_qd", (K, n)), ("nbr_weight", (K,)), ("nbr_mask", (K,))]
        if self.stale_flags:
            stale = ("nbr_stale_count", (1,)) if self.aggregated else ("nbr_stale", (K,))
            shapes += [("leader_stale", (1,)), stale]
        if self.features:
            shapes += [(name, (n,)) for name in FEATURE_FIELDS]
        for name, size, _bound in self.extra:
            if any(name == existing for existing, _ in shapes):
                raise ValueError(f"a task's observation entry {name!r} clashes with a built-in field")
            shapes.append((name, (size,)))
        out, start = {}, 0
        for name, shape in shapes:
            size = int(np.prod(shape))
            out[name] = (slice(start, start + size), shape)
            start += size
        return out

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.fields)

    @cached_property
    def dim(self) -> int:
        return max(s.stop for s, _ in self.fields.values())

    def slice(self, name: str) -> slice:
        return self._field(name)[0]

    def shape(self, name: str) -> tuple[int, ...]:
        return self._field(name)[1]

    def get(self, obs: ObsArray, name: str) -> ObsArray:
        """Field ``name`` of observations of shape (..., dim), as shape (..., *field_shape)."""
        sl, shape = self._field(name)
        return obs[..., sl].reshape(obs.shape[:-1] + shape)

    def _field(self, name: str) -> tuple[slice, tuple[int, ...]]:
        try:
            return self.fields[name]
        except KeyError:
            raise KeyError(f"no observation field {name!r}; fields are {list(self.fields)}") from None

    def bounds(
        self,
        speed_bound: float,
        position_bound: float,
        leader_bound: tuple[float, float, float],
        weight_bound: float,
    ) -> tuple[ObsArray, ObsArray]:
        """(low, high) of the observation Box, float64 of shape (dim,).

        Own and neighbour angles lie within ``position_bound`` rad and velocities within
        ``speed_bound`` rad/s (beyond either the episode terminates as diverged); the
        leader's fields lie within ``leader_bound`` = (rad, rad/s, rad/s²); weights are
        in [0, ``weight_bound``]; masks lie in [0, 1]. Aggregated sums of at most K
        neighbours: |Σ_j a_ij q_j| ≤ K w̄ p̄, the degree in [0, K w̄], counts in [0, K].
        """
        low = np.zeros(self.dim)
        high = np.full(self.dim, float(weight_bound))
        most = self.max_degree * float(weight_bound)  # the largest weighted degree K w̄
        symmetric = {
            "own_q": position_bound,
            "nbr_q": position_bound,
            "own_qd": speed_bound,
            "nbr_qd": speed_bound,
            "leader_q": leader_bound[0],
            "leader_qd": leader_bound[1],
            "leader_qdd": leader_bound[2],
            "nbr_q_sum": most * position_bound,
            "nbr_qd_sum": most * speed_bound,
        }
        for name, bound in symmetric.items():
            if name in self.fields:
                low[self.slice(name)], high[self.slice(name)] = -bound, bound
        for name in ("leader_mask", "nbr_mask", "leader_stale", "nbr_stale"):
            if name in self.fields:
                high[self.slice(name)] = 1.0
        if self.aggregated:
            high[self.slice("nbr_degree")] = most
            for name in ("nbr_count", "nbr_stale_count"):
                if name in self.fields:
                    high[self.slice(name)] = float(self.max_degree)
        if self.features:
            # |ξ_i| ≤ (Σ_j a_ij + b_i)·(p̄ + p̄), with Σ_j a_ij + b_i ≤ (K + 1) w̄
            gain = (self.max_degree + 1) * weight_bound
            speed = max(speed_bound, leader_bound[1])
            xi, xi_rate = gain * 2 * position_bound, gain * 2 * speed
            error = position_bound + leader_bound[0]
            feature_bounds = {
                "feat_sin_q": 1.0,
                "feat_cos_q": 1.0,
                "feat_qd": speed_bound / SPEED_SCALE,
                "feat_xi": xi / ANGLE_SCALE,
                "feat_xi_log": float(symlog(xi, ANGLE_LOG[0], log_norm(ANGLE_LOG))),
                "feat_xi_rate": xi_rate / SPEED_SCALE,
                "feat_xi_rate_log": float(symlog(xi_rate, SPEED_LOG[0], log_norm(SPEED_LOG))),
                "feat_e": error / ANGLE_SCALE,
                "feat_e_log": float(symlog(error, ANGLE_LOG[0], log_norm(ANGLE_LOG))),
                "feat_leader_qd": leader_bound[1] / SPEED_SCALE,
                "feat_leader_qdd": leader_bound[2] / ACCEL_SCALE,
            }
            for name, bound in feature_bounds.items():
                low[self.slice(name)], high[self.slice(name)] = -bound, bound
        for name, _size, bound in self.extra:
            low[self.slice(name)], high[self.slice(name)] = -bound, bound
        return low, high


def build_observations(
    layout: ObservationLayout,
    q: ObsArray,
    qd: ObsArray,
    nbr_q: ObsArray,
    nbr_qd: ObsArray,
    leader: tuple[ObsArray, ObsArray, ObsArray],
    leader_mask: ObsArray,
    leader_gain: ObsArray,
    nbr_weight: ObsArray,
    nbr_mask: ObsArray,
    out: ObsArray,
    stale: tuple[ObsArray, ObsArray] | None = None,
) -> ObsArray:
    """Write every agent's observation into ``out``, shape (B, m, dim).

    Args:
        q, qd: own state, (B, m, n).
        nbr_q, nbr_qd: received neighbour data per slot, (B, m, K, n); padding slots
            must already be zero.
        leader: (q0, q̇0, q̈0), each (B, n), or (B, m, n) when each follower receives
            its own (delayed or held) copy.
        leader_mask: (m, 3) or (B, m, 3); what each follower receives of the leader.
        leader_gain: b, (m,) or (B, m).
        nbr_weight, nbr_mask: (m, K) or (B, m, K).
        stale: (leader_stale (B, m), nbr_stale (B, m, K)) for a ``stale_flags`` layout.
    """
    if layout.aggregated:
        raise ValueError("build_observations fills a padded layout; use build_aggregated_observations")
    B, m, _n = q.shape
    get = layout.slice
    _write_own_and_leader(layout, q, qd, leader, leader_mask, leader_gain, out)
    out[..., get("nbr_q")] = nbr_q.reshape(B, m, -1)
    out[..., get("nbr_qd")] = nbr_qd.reshape(B, m, -1)
    out[..., get("nbr_weight")] = nbr_weight
    out[..., get("nbr_mask")] = nbr_mask
    if stale is not None:
        out[..., get("leader_stale")] = stale[0][..., None]
        out[..., get("nbr_stale")] = stale[1]
    return out


def build_aggregated_observations(
    layout: ObservationLayout,
    q: ObsArray,
    qd: ObsArray,
    sums: tuple[ObsArray, ObsArray, ObsArray, ObsArray],
    leader: tuple[ObsArray, ObsArray, ObsArray],
    leader_mask: ObsArray,
    leader_gain: ObsArray,
    out: ObsArray,
    stale: tuple[ObsArray, ObsArray] | None = None,
) -> ObsArray:
    """Write every agent's observation of an ``aggregated`` layout into ``out`` (B, m, dim).

    Args:
        q, qd, leader, leader_mask, leader_gain: as :func:`build_observations`.
        sums: (Σ_j a_ij q_j (B, m, n) rad, Σ_j a_ij q̇_j (B, m, n) rad/s, degree Σ_j a_ij
            and neighbour count, each (m,) or (B, m)), from :mod:`sync_env.neighbour_sums`.
        stale: (leader_stale (B, m), stale neighbour count (B, m)) for a ``stale_flags`` layout.
    """
    if not layout.aggregated:
        raise ValueError("build_aggregated_observations fills an aggregated layout; use build_observations")
    get = layout.slice
    _write_own_and_leader(layout, q, qd, leader, leader_mask, leader_gain, out)
    q_sum, qd_sum, degree, count = sums
    out[..., get("nbr_q_sum")] = q_sum
    out[..., get("nbr_qd_sum")] = qd_sum
    out[..., get("nbr_degree")] = degree[..., None]
    out[..., get("nbr_count")] = count[..., None]
    if stale is not None:
        out[..., get("leader_stale")] = stale[0][..., None]
        out[..., get("nbr_stale_count")] = stale[1][..., None]
    return out


def _write_own_and_leader(
    layout: ObservationLayout,
    q: ObsArray,
    qd: ObsArray,
    leader: tuple[ObsArray, ObsArray, ObsArray],
    leader_mask: ObsArray,
    leader_gain: ObsArray,
    out: ObsArray,
) -> None:
    """The fields both layouts share, own_q to leader_gain, into ``out`` (B, m, dim)."""
    get = layout.slice
    out[..., get("own_q")] = q
    out[..., get("own_qd")] = qd
    for k, name in enumerate(LEADER_MASK_FIELDS):
        # (B, 1, n) * (·, m, 1): zero where follower i does not receive this signal
        lead = leader[k] if leader[k].ndim == 3 else leader[k][:, None, :]
        out[..., get(name)] = lead * leader_mask[..., k : k + 1]
    out[..., get("leader_mask")] = leader_mask
    out[..., get("leader_gain")] = leader_gain[..., None]


def write_features(layout: ObservationLayout, obs: ObsArray) -> ObsArray:
    """Fill the learning-feature fields of ``obs`` (B, m, dim) in place from its other
    fields, so from what each agent observes; returns ``obs``.

    Computed in float64 with sums in slot order, as the compiled kernel
    (:func:`sync_env.kernels.feature_loop`) does, so that both give the same bits. An
    aggregated layout's ξ_i is d_i q_i − Σ_j a_ij q_j + b_i (q_i − q0), as
    :func:`sync_env.neighbour_sums.aggregated_feature_loop` computes it."""

    def get(name: str) -> ObsArray:
        return layout.get(obs, name).astype(np.float64)

    q, qd = get("own_q"), get("own_qd")  # (B, m, n)
    lmask, gain = get("leader_mask"), get("leader_gain")  # (B, m, 3), (B, m, 1)
    q0, qd0, qdd0 = get("leader_q"), get("leader_qd"), get("leader_qdd")
    has_q0, has_qd0 = lmask[..., 0:1], lmask[..., 1:2]
    if layout.aggregated:
        degree = get("nbr_degree")  # (B, m, 1)
        xi = degree * q - get("nbr_q_sum")
        xi_rate = degree * qd - get("nbr_qd_sum")
    else:
        nbr_q, nbr_qd = get("nbr_q"), get("nbr_qd")  # (B, m, K, n)
        weight = get("nbr_weight") * get("nbr_mask")  # (B, m, K)
        xi, xi_rate = np.zeros(q.shape), np.zeros(q.shape)
        for k in range(layout.max_degree):
            w = weight[..., k : k + 1]
            xi = xi + w * (q - nbr_q[:, :, k])
            xi_rate = xi_rate + w * (qd - nbr_qd[:, :, k])
    xi = xi + (gain * has_q0) * (q - q0)
    xi_rate = xi_rate + (gain * has_qd0) * (qd - qd0)
    e = has_q0 * (q - q0)
    angle_norm, speed_norm = log_norm(ANGLE_LOG), log_norm(SPEED_LOG)
    sin_q, cos_q = sincos(q)  # the dynamics' polynomial sincos: the feature kernel's bits
    values = {
        "feat_sin_q": sin_q,
        "feat_cos_q": cos_q,
        "feat_qd": qd / SPEED_SCALE,
        "feat_xi": xi / ANGLE_SCALE,
        "feat_xi_log": symlog(xi, ANGLE_LOG[0], angle_norm),
        "feat_xi_rate": xi_rate / SPEED_SCALE,
        "feat_xi_rate_log": symlog(xi_rate, SPEED_LOG[0], speed_norm),
        "feat_e": e / ANGLE_SCALE,
        "feat_e_log": symlog(e, ANGLE_LOG[0], angle_norm),
        "feat_leader_qd": qd0 / SPEED_SCALE,
        "feat_leader_qdd": qdd0 / ACCEL_SCALE,
    }
    for name, value in values.items():
        obs[..., layout.slice(name)] = value
    return obs
