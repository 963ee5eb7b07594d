"""Any fixed-base robot from a URDF, through Pinocchio, as a batched Lagrangian model.

M(q) comes from the CRBA (``pinocchio.crba``), C(q, q̇) from
``pinocchio.computeCoriolisMatrix`` (the Christoffel form, so Ṁ − 2C is skew-symmetric),
g(q) from ``pinocchio.computeGeneralizedGravity`` and q̈ from the articulated-body
algorithm (``pinocchio.aba``). q̈, what the integrator calls four times per RK4 step,
runs for the whole batch in one call of Pinocchio's C++ loop over configurations
(``pinocchio.abaInParallel`` on one thread); the other methods, called once per step
at most, loop over the arms in Python (a few µs of C++ per call for a UR5). Those are the
numpy backend's dynamics. The compiled backend steps the same chain without Pinocchio:
:meth:`URDFModel.chain` hands the URDF's joints and inertias to
:mod:`sync_env.chain_dynamics`, whose compiled ABA and RK4 are the model's
:meth:`~URDFModel.compiled_advance` (and its gravity :meth:`~URDFModel.compiled_gravity`,
the reward's static load); they agree with Pinocchio's to round-off (tests/test_chain_dynamics.py).

Pinocchio is an optional dependency (the ``urdf`` extra: ``pip install "lagrangian-sync-env[urdf]"``,
which brings ``pin`` and ``example-robot-data``); it is imported when a model is built,
never by ``import sync_env``.

Per-arm parameters are (mass_scale, g0): every link's mass and inertia times
``mass_scale`` (M, C and g scale with it), gravity g0 m/s² along the URDF's −z. The
geometry is the URDF's. :attr:`URDFModel.effort_limit` and
:attr:`URDFModel.position_limits` are the URDF's joint limits (see :func:`urdf_bounds`).
"""

from __future__ import annotations

import functools
import importlib.metadata
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from sync_env import chain_dynamics
from sync_env.arrays import FloatArray
from sync_env.extras import install_hint

EXTRA_HINT = f"{install_hint('urdf')} (the pin and example-robot-data packages)"

# Pinocchio's one-DOF joints that sync_env.chain_dynamics steps: name -> (prismatic?, fixed axis or None)
_CHAIN_JOINTS: dict[str, tuple[bool, tuple[float, float, float] | None]] = {
    "JointModelRX": (False, (1.0, 0.0, 0.0)),
    "JointModelRY": (False, (0.0, 1.0, 0.0)),
    "JointModelRZ": (False, (0.0, 0.0, 1.0)),
    "JointModelRevoluteUnaligned": (False, None),
    "JointModelPX": (True, (1.0, 0.0, 0.0)),
    "JointModelPY": (True, (0.0, 1.0, 0.0)),
    "JointModelPZ": (True, (0.0, 0.0, 1.0)),
    "JointModelPrismaticUnaligned": (True, None),
}

# short names for URDFs shipped by example-robot-data (paths inside its robots/ folder)
KNOWN_ROBOTS: dict[str, str] = {
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur5_limited": "ur_description/urdf/ur5_joint_limited_robot.urdf",
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum_simple.urdf",
}


def pinocchio() -> Any:
    """The ``pinocchio`` module, or an ImportError that names the extra to install."""
    try:
        import pinocchio as pin
    except ImportError as exc:
        raise ImportError(f"URDF robot models need Pinocchio: {EXTRA_HINT}") from exc
    return pin


def example_robots_dir() -> Path:
    """The ``robots`` folder of the installed example-robot-data (its wheel puts it under
    cmeel.prefix/share), found through the package's file list."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:
        raise FileNotFoundError(f"example-robot-data is not installed: {EXTRA_HINT}") from exc
    for f in dist.files or ():
        parts = Path(str(f)).parts
        if "example-robot-data" in parts and "robots" in parts:
            cut = parts.index("robots", parts.index("example-robot-data"))
            return Path(str(dist.locate_file(Path(*parts[: cut + 1]))))
    raise FileNotFoundError("example-robot-data is installed but ships no robots/ folder")


def resolve_urdf(robot: str | os.PathLike[str]) -> Path:
    """A URDF path from a file path, a path inside example-robot-data's robots/ folder,
    or a short name in :data:`KNOWN_ROBOTS`."""
    path = Path(robot)
    if path.is_file():
        return path.resolve()
    relative = KNOWN_ROBOTS.get(str(robot), str(robot))
    candidate = example_robots_dir() / relative
    if candidate.is_file():
        return candidate
    raise FileNotFoundError(
        f"no URDF {robot!r}: give a file path, a path under {example_robots_dir()}, or one of "
        f"{sorted(KNOWN_ROBOTS)}"
    )


@dataclass(frozen=True)
class URDFParams:
    """Per-arm parameters of a URDF robot: a mass scale on every link and gravity."""

    mass_scale: float = 1.0  # [-] links' masses and inertias × this
    g0: float = 9.81  # [m/s²] along the URDF's −z

    def __post_init__(self) -> None:
        for name in ("mass_scale", "g0"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"URDFParams.{name} must be a finite number, got {value!r}")
        if self.mass_scale <= 0:
            raise ValueError(f"URDFParams.mass_scale must be > 0, got {self.mass_scale}")
        if self.g0 < 0:
            raise ValueError(f"URDFParams.g0 must be >= 0 m/s², got {self.g0}")


class URDFModel:
    """A URDF robot as a :class:`~sync_env.robot.LagrangianModel`.

    Args:
        robot: a URDF file, a path inside example-robot-data's robots/ folder or a
            short name ("ur5"; :data:`KNOWN_ROBOTS`).
        plane: the two world axes (0 = x, 1 = y, 2 = z) that :meth:`forward_kinematics`
            projects the joints onto for 2-D drawing; default (0, 2), the vertical x–z plane.

    Only revolute/prismatic chains with nq = nv (no free-flyer, no continuous joints
    in cos/sin form) are supported: the simulator's joint arrays are q ∈ Rⁿ.
    """

    params_type: ClassVar[type] = URDFParams
    param_names: ClassVar[tuple[str, ...]] = ("mass_scale", "g0")

    def __init__(self, robot: str | os.PathLike[str], plane: tuple[int, int] = (0, 2)) -> None:
        self.path = resolve_urdf(robot)
        self.robot = str(robot)
        if len(plane) != 2 or any(a not in (0, 1, 2) for a in plane) or plane[0] == plane[1]:
            raise ValueError(f"plane must be two different world axes out of 0, 1, 2, got {plane!r}")
        self.plane = (int(plane[0]), int(plane[1]))
        self._build()

    def _build(self) -> None:
        pin = pinocchio()
        model = pin.buildModelFromUrdf(str(self.path))
        if model.nq != model.nv:
            raise ValueError(
                f"{self.path.name} has nq = {model.nq} != nv = {model.nv} (a free-flyer or continuous "
                "joint): only chains with one angle per joint are supported"
            )
        self._pin, self._model, self._data = pin, model, model.createData()
        self._g0 = float(-model.gravity.linear[2])
        self._pools: dict[float, Any] = {}  # the batched ABA's model and data, per gravity
        self.n_dof = int(model.nv)
        self.name = f"urdf_{model.name or self.path.stem}"
        self._tip_frame = len(model.frames) - 1
        self._chain = pinocchio_chain(model)
        self._packed = None if self._chain is None else self._chain.packed()

    def __getstate__(self) -> dict[str, Any]:  # Pinocchio's objects are rebuilt, not pickled
        return {"path": self.path, "robot": self.robot, "plane": self.plane}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._build()

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and (other.path, other.plane) == (self.path, self.plane)  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((type(self), self.path, self.plane))

    def __repr__(self) -> str:
        return f"URDFModel({self.robot!r})"

    @property
    def chain(self) -> chain_dynamics.Chain | None:
        """The URDF's joints and inertias as a :class:`sync_env.chain_dynamics.Chain`
        (None when some joint is not a one-DOF revolute or prismatic one)."""
        return self._chain

    def compiled_advance(self) -> Any:
        """The compiled control-period step (:func:`sync_env.chain_dynamics.advance_chain`
        on this chain), the same call as :func:`sync_env.kernels.advance_two_link`; None
        without numba or without a :attr:`chain`."""
        built = chain_dynamics.compiled() if self._packed is not None else None
        return None if built is None else functools.partial(built[0], self._packed)

    def compiled_gravity(self) -> Any:
        """``gravity(q (B, m, n), params (1 or B, m, 2), out (B, m, n))``: :meth:`gravity`
        compiled (:func:`sync_env.chain_dynamics.gravity_arms`); None as for :meth:`compiled_advance`."""
        built = chain_dynamics.compiled() if self._packed is not None else None
        return None if built is None else functools.partial(built[1], self._packed)

    # ------------------------------------------------------------------ limits

    @property
    def effort_limit(self) -> FloatArray:
        """|τ| limit per joint from the URDF, N·m (inf where the URDF gives none)."""
        limit = np.array(self._model.effortLimit, dtype=float)
        return np.where(limit > 0, limit, np.inf)

    @property
    def position_limits(self) -> FloatArray:
        """(lower, upper) joint limits from the URDF, shape (2, n), rad."""
        return np.stack([np.array(self._model.lowerPositionLimit), np.array(self._model.upperPositionLimit)])

    # ------------------------------------------------------------------ model

    def stack_params(self, robots: tuple[Any, ...]) -> FloatArray:
        for i, robot in enumerate(robots):
            if not isinstance(robot, URDFParams):
                raise TypeError(f"robot {i} is {type(robot).__name__}; URDFModel needs URDFParams")
        return np.array([[r.mass_scale, r.g0] for r in robots], dtype=float)

    def _each(
        self, arrays: tuple[FloatArray, ...], params: FloatArray, fn: Any, out_tail: tuple[int, ...]
    ) -> FloatArray:
        """``fn(*rows, scale, g0)`` for every arm of the broadcast batch, stacked to
        (..., *out_tail). The per-arm loop is the cost of a step: everything that can
        be is done once per call, before it."""
        lead = np.broadcast_shapes(*(a.shape[:-1] for a in arrays), params.shape[:-1])

        def flat(a: FloatArray) -> FloatArray:
            if a.shape[:-1] != lead:
                a = np.broadcast_to(a, (*lead, a.shape[-1]))
            return np.ascontiguousarray(a, dtype=np.float64).reshape(-1, a.shape[-1])

        rows = [flat(a) for a in arrays]
        scales = flat(params).tolist()
        out = np.empty((len(scales), *out_tail))
        if len(rows) == 1:
            (x,) = rows
            for k, (s, g0) in enumerate(scales):
                out[k] = fn(x[k], s, g0)
        elif len(rows) == 2:
            x, v = rows
            for k, (s, g0) in enumerate(scales):
                out[k] = fn(x[k], v[k], s, g0)
        else:
            x, v, t = rows
            for k, (s, g0) in enumerate(scales):
                out[k] = fn(x[k], v[k], t[k], s, g0)
        return out.reshape(*lead, *out_tail)

    def _set_gravity(self, g0: float) -> None:
        if g0 != self._g0:  # Pinocchio's gravity is a model field; reset it only on a change
            self._model.gravity.linear = np.array([0.0, 0.0, -g0])
            self._g0 = g0

    def mass_matrix(self, q: FloatArray, params: FloatArray) -> FloatArray:
        pin, model, data = self._pin, self._model, self._data

        def one(qk: FloatArray, s: float, _g0: float) -> FloatArray:
            M = pin.crba(model, data, qk)
            return s * np.triu(M) + s * np.triu(M, 1).T  # CRBA fills the upper triangle

        return self._each((q,), params, one, (self.n_dof, self.n_dof))

    def coriolis_matrix(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        pin, model, data = self._pin, self._model, self._data
        return self._each(
            (q, qd), params, lambda qk, vk, s, _g0: s * pin.computeCoriolisMatrix(model, data, qk, vk),
            (self.n_dof, self.n_dof),
        )  # fmt: skip

    def gravity(self, q: FloatArray, params: FloatArray) -> FloatArray:
        pin, model, data = self._pin, self._model, self._data

        def one(qk: FloatArray, s: float, g0: float) -> FloatArray:
            self._set_gravity(g0)
            return s * pin.computeGeneralizedGravity(model, data, qk)

        return self._each((q,), params, one, (self.n_dof,))

    def forward_dynamics(
        self, q: FloatArray, qd: FloatArray, tau: FloatArray, params: FloatArray
    ) -> FloatArray:
        """q̈ = (s M)⁻¹ (τ − s (C q̇ + g)) = M⁻¹ (τ/s − C q̇ − g), (..., n), rad/s²: the
        ABA of every arm in one C++ loop per gravity value in the batch (usually one;
        ``pinocchio.abaInParallel`` agrees with ``pinocchio.aba`` arm by arm to 1e-12)."""
        n = q.shape[-1]
        if not (q.shape == qd.shape == tau.shape and params.shape[:-1] == q.shape[-params.ndim : -1]):
            lead = np.broadcast_shapes(q.shape[:-1], qd.shape[:-1], tau.shape[:-1], params.shape[:-1])
            q, qd, tau = (np.broadcast_to(a, (*lead, n)) for a in (q, qd, tau))
            params = np.broadcast_to(params, (*lead, params.shape[-1]))
        lead = q.shape[:-1]  # params broadcast against it from the right: (m, P) or (B, m, P)
        x, v = (np.ascontiguousarray(a, dtype=np.float64).reshape(-1, n) for a in (q, qd))
        scaled = np.ascontiguousarray(tau / params[..., :1], dtype=np.float64).reshape(-1, n)
        out = np.empty_like(x)
        gravities = params[..., 1]
        g0 = gravities.flat[0]
        if np.all(gravities == g0):
            self._batched_aba(float(g0), x, v, scaled, out)
        else:  # one C++ loop per gravity value
            gravities = np.broadcast_to(gravities, lead).reshape(-1)
            for g in np.unique(gravities):
                arms = gravities == g
                part = np.empty((int(arms.sum()), n))
                self._batched_aba(float(g), x[arms], v[arms], scaled[arms], part)
                out[arms] = part
        return out.reshape(*lead, n)

    def _batched_aba(
        self, g0: float, q: FloatArray, qd: FloatArray, tau: FloatArray, out: FloatArray
    ) -> None:
        """``out`` (N, n) = the ABA of the N arms (rows of q, q̇, τ, C-contiguous) under gravity g0."""
        pool = self._pools.get(g0)
        if pool is None:  # a copy of the model with this gravity
            self._set_gravity(g0)
            pool = self._pools[g0] = self._pin.ModelPool(self._model, 1)
        # rows (N, n) in C order are Pinocchio's (n, N) column-major batches, transposed
        self._pin.abaInParallel(1, pool, q.T, qd.T, tau.T, out.T)

    def potential_energy(self, q: FloatArray, params: FloatArray) -> FloatArray:
        """Gravitational potential energy, world origin at height 0, J."""
        pin, model, data = self._pin, self._model, self._data

        def one(qk: FloatArray, s: float, g0: float) -> FloatArray:
            self._set_gravity(g0)
            return np.array([s * pin.computePotentialEnergy(model, data, qk)])

        return self._each((q,), params, one, (1,))[..., 0]

    def energy(self, q: FloatArray, qd: FloatArray, params: FloatArray) -> FloatArray:
        pin, model, data = self._pin, self._model, self._data

        def one(qk: FloatArray, vk: FloatArray, s: float, g0: float) -> FloatArray:
            self._set_gravity(g0)
            kinetic = pin.computeKineticEnergy(model, data, qk, vk)
            return np.array([s * (kinetic + pin.computePotentialEnergy(model, data, qk))])

        return self._each((q, qd), params, one, (1,))[..., 0]

    def joint_positions(self, q: FloatArray) -> FloatArray:
        """World positions of the n joints and the last frame (the tip), (..., n + 1, 3), m."""
        pin, model, data = self._pin, self._model, self._data

        def one(qk: FloatArray, _s: float, _g0: float) -> FloatArray:
            pin.forwardKinematics(model, data, qk)
            pin.updateFramePlacements(model, data)
            joints = [np.array(data.oMi[j].translation) for j in range(1, model.njoints)]
            return np.stack([*joints, np.array(data.oMf[self._tip_frame].translation)])

        return self._each((q,), np.ones((1, 2)), one, (self.n_dof + 1, 3))

    def forward_kinematics(self, q: FloatArray, params: FloatArray) -> FloatArray:
        """:meth:`joint_positions` projected on :attr:`plane`, (..., n + 1, 2), m (the
        geometry does not depend on ``params``; the shape broadcasts with it)."""
        lead = np.broadcast_shapes(q.shape[:-1], params.shape[:-1])
        points = self.joint_positions(np.broadcast_to(q, (*lead, q.shape[-1])))
        return points[..., list(self.plane)]

    def reach(self, params: FloatArray) -> FloatArray:
        """The chain's length from the world origin through every joint to the tip (a
        bound on the tip's distance from the origin), m; shape (...) of params."""
        points = self.joint_positions(np.zeros((1, self.n_dof)))[0]
        length = np.linalg.norm(points[0]) + np.sum(np.linalg.norm(np.diff(points, axis=0), axis=-1))
        return np.full(params.shape[:-1], float(length))


def pinocchio_chain(model: Any) -> chain_dynamics.Chain | None:
    """A Pinocchio model's joints as a :class:`sync_env.chain_dynamics.Chain` (placements,
    axes, inertias, armature), or None when some joint is not one of :data:`_CHAIN_JOINTS`."""
    fields: dict[str, list[Any]] = {name: [] for name in chain_dynamics.Chain.__dataclass_fields__}
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = _CHAIN_JOINTS.get(joint.shortname())
        if kind is None or joint.nq != 1:
            return None
        prismatic, axis = kind
        place, body = model.jointPlacements[j], model.inertias[j]
        values = {
            "parent": int(model.parents[j]) - 1,  # Pinocchio's joint 0 is the base
            "rotation": np.array(place.rotation),
            "translation": np.array(place.translation),
            "axis": np.array(joint.extract().axis if axis is None else axis, dtype=float),
            "prismatic": prismatic,
            "mass": float(body.mass),
            "com": np.array(body.lever),
            "inertia": np.array(body.inertia),
            "armature": float(model.armature[joint.idx_v]),
        }
        for name, value in values.items():
            fields[name].append(value)
    return chain_dynamics.Chain(**{name: np.array(values) for name, values in fields.items()})


def urdf_bounds(model: URDFModel) -> dict[str, Any]:
    """What a URDF's limits give a scenario, under the names of its fields:
    ``torque_limit``, the per-joint effort limits (a tuple of n floats, N·m; None when
    some joint has none: a per-joint limit must be finite, so give the scenario one
    yourself), and ``position_limits``, (2, n) rad (lower, upper), or None when some
    joint has no finite range (a continuous joint)."""
    effort = model.effort_limit
    position = model.position_limits
    ranged = np.all(np.isfinite(position)) and np.all(position[0] < position[1])
    return {
        "torque_limit": tuple(float(x) for x in effort) if np.all(np.isfinite(effort)) else None,
        "position_limits": position if ranged else None,
    }


__all__ = [
    "KNOWN_ROBOTS",
    "URDFModel",
    "URDFParams",
    "example_robots_dir",
    "pinocchio",
    "pinocchio_chain",
    "resolve_urdf",
    "urdf_bounds",
]
