"""Compiled rigid-body dynamics of a fixed-base tree of one-degree-of-freedom joints
(revolute or prismatic): q̈ by the articulated-body algorithm and g(q) by recursive
Newton–Euler, one arm at a time in plain loops that numba compiles, batched over arms,
and the control-period RK4 step around them (the URDF robots' compiled advance,
:meth:`sync_env.urdf_model.URDFModel.compiled_advance`).

Conventions (Featherstone's algorithms in Pinocchio's layout): a spatial motion is
(v, ω), linear part first, a spatial force (f, n); joint i's frame sits in its parent's
frame at a fixed placement (R, p) and then moves by the joint, a rotation by q_i about
the unit ``axis`` (revolute) or a translation q_i · axis (prismatic); body i's inertia is
its mass, centre of mass and rotational inertia about the centre of mass, all in joint
i's frame. Gravity is g0 m/s² along the base frame's −z. A :class:`Chain` holds those
arrays; :meth:`Chain.packed` is the one (n, PACKED_WIDTH) array the kernels read.

Everything here is plain Python on arrays: the numpy backend never calls it (the URDF
model's numpy methods are Pinocchio's); tests call the functions uncompiled too.
"""

from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from sync_env import chain_advance
from sync_env.arrays import FloatArray, IntArray

# the packed row of one joint: placement rotation (row-major) and translation, axis,
# prismatic flag, armature, parent (-1: the base), the body's 6x6 spatial inertia
# (row-major, (v, ω) order), its mass and centre of mass
_R, _P, _AXIS, _PRISMATIC, _ARMATURE, _PARENT, _INERTIA, _MASS, _COM = 0, 9, 12, 15, 16, 17, 18, 54, 55
PACKED_WIDTH = 58
"""Columns of :meth:`Chain.packed`."""


def _array(name: str, value: Any, shape: tuple[int, ...]) -> FloatArray:
    out = np.array(value, dtype=float)
    if out.shape != shape or not np.all(np.isfinite(out)):
        raise ValueError(f"Chain.{name} must be finite with shape {shape}, got shape {out.shape}")
    return out


@dataclass(frozen=True, eq=False)
class Chain:
    """A fixed-base kinematic tree of n one-DOF joints, parents before children.

    Args:
        parent: (n,) int, each joint's parent joint, -1 for the base; parent[i] < i.
        rotation: (n, 3, 3) joint i's frame in its parent's at q = 0 (rotation).
        translation: (n, 3) m, its origin there.
        axis: (n, 3) unit joint axes in the joint's own frame.
        prismatic: (n,) bool, True for a sliding joint (q in m), False for a revolute one (rad).
        mass: (n,) kg, body i's mass (>= 0).
        com: (n, 3) m, its centre of mass in joint i's frame.
        inertia: (n, 3, 3) kg·m², its rotational inertia about the centre of mass, joint frame.
        armature: (n,) kg·m² (or kg), rotor inertia added to the joint's own inertia.
    """

    parent: IntArray
    rotation: FloatArray
    translation: FloatArray
    axis: FloatArray
    prismatic: Any
    mass: FloatArray
    com: FloatArray
    inertia: FloatArray
    armature: FloatArray

    def __post_init__(self) -> None:
        parent = np.array(self.parent, dtype=np.int64).reshape(-1)
        n = parent.shape[0]
        if n < 1 or np.any(parent < -1) or np.any(parent >= np.arange(n)):
            raise ValueError(f"Chain.parent must list parents before children (-1: the base), got {parent}")
        shapes = {"rotation": (n, 3, 3), "translation": (n, 3), "axis": (n, 3), "mass": (n,),
                  "com": (n, 3), "inertia": (n, 3, 3), "armature": (n,)}  # fmt: skip
        values = {name: _array(name, getattr(self, name), shape) for name, shape in shapes.items()}
        if not np.allclose(np.linalg.norm(values["axis"], axis=-1), 1.0, rtol=0, atol=1e-12):
            raise ValueError("Chain.axis rows must be unit vectors")
        rotation = values["rotation"]
        if not np.allclose(rotation @ np.swapaxes(rotation, -1, -2), np.eye(3), rtol=0, atol=1e-9):
            raise ValueError("Chain.rotation entries must be rotation matrices")
        if np.any(values["mass"] < 0) or np.any(values["armature"] < 0):
            raise ValueError("Chain.mass and Chain.armature must be >= 0")
        inertia = values["inertia"]
        scale = max(float(np.abs(inertia).max()), 1e-300)
        symmetric = np.allclose(inertia, np.swapaxes(inertia, -1, -2), rtol=0, atol=1e-12 * scale)
        if not symmetric or np.linalg.eigvalsh(inertia).min() < -1e-12 * scale:
            raise ValueError("Chain.inertia entries must be symmetric positive semi-definite matrices")
        prismatic = np.array(self.prismatic, dtype=bool).reshape(-1)
        if prismatic.shape != (n,):
            raise ValueError(f"Chain.prismatic needs one flag per joint ({n}), got {prismatic.shape}")
        object.__setattr__(self, "parent", parent)
        object.__setattr__(self, "prismatic", prismatic)
        for name, value in values.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n_dof(self) -> int:
        return int(self.parent.shape[0])

    def spatial_inertia(self) -> FloatArray:
        """(n, 6, 6) each body's spatial inertia about its joint frame's origin, (v, ω)
        order: [[m 1, −m ĉ], [m ĉ, I_c − m ĉ ĉ]]."""
        n = self.n_dof
        out = np.zeros((n, 6, 6))
        for i in range(n):
            m, c = self.mass[i], self.com[i]
            hat = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
            out[i, :3, :3] = m * np.eye(3)
            out[i, :3, 3:] = -m * hat
            out[i, 3:, :3] = m * hat
            out[i, 3:, 3:] = self.inertia[i] - m * hat @ hat
        return out

    def packed(self) -> FloatArray:
        """The (n, PACKED_WIDTH) array the kernels read (see the module's column layout)."""
        n = self.n_dof
        out = np.zeros((n, PACKED_WIDTH))
        out[:, _R:_P] = self.rotation.reshape(n, 9)
        out[:, _P:_AXIS] = self.translation
        out[:, _AXIS:_PRISMATIC] = self.axis
        out[:, _PRISMATIC] = self.prismatic
        out[:, _ARMATURE] = self.armature
        out[:, _PARENT] = self.parent
        out[:, _INERTIA:_MASS] = self.spatial_inertia().reshape(n, 36)
        out[:, _MASS] = self.mass
        out[:, _COM:PACKED_WIDTH] = self.com
        return out


# ----------------------------------------------------------------------------- one arm
# Plain loops on one arm's arrays, registered with numba by ``compiled``. ``frames``
# (n, 12) holds each joint's placement in its parent's at the current q (R row-major,
# then p); ``vec`` (n, 6, 6) rows: each body's velocity, bias acceleration, bias force,
# U = I^A S (the momentum I v before it), acceleration, then (D, u) of its joint;
# ``art`` (n, 6, 6) the articulated inertias; ``tmp`` (9, 6) work space.


def joint_frames(chain, q, frames):  # type: ignore[no-untyped-def]
    """frames[i] = joint i's placement in its parent's frame at angle (or offset) q[i]."""
    for i in range(chain.shape[0]):
        row = chain[i]
        ax, ay, az = row[_AXIS], row[_AXIS + 1], row[_AXIS + 2]
        f = frames[i]
        if row[_PRISMATIC] != 0.0:  # R = R_p, p = p_p + R_p a q
            for r in range(3):
                f[3 * r] = row[3 * r]
                f[3 * r + 1] = row[3 * r + 1]
                f[3 * r + 2] = row[3 * r + 2]
                f[9 + r] = row[_P + r] + q[i] * (row[3 * r] * ax + row[3 * r + 1] * ay + row[3 * r + 2] * az)
        else:  # R = R_p · Rodrigues(a, q), p = p_p
            s = math.sin(q[i])
            c = math.cos(q[i])
            t = 1.0 - c
            j00, j01, j02 = c + ax * ax * t, ax * ay * t - az * s, ax * az * t + ay * s
            j10, j11, j12 = ay * ax * t + az * s, c + ay * ay * t, ay * az * t - ax * s
            j20, j21, j22 = az * ax * t - ay * s, az * ay * t + ax * s, c + az * az * t
            for r in range(3):
                a0, a1, a2 = row[3 * r], row[3 * r + 1], row[3 * r + 2]
                f[3 * r] = a0 * j00 + a1 * j10 + a2 * j20
                f[3 * r + 1] = a0 * j01 + a1 * j11 + a2 * j21
                f[3 * r + 2] = a0 * j02 + a1 * j12 + a2 * j22
                f[9 + r] = row[_P + r]


def motion_in_child(f, m, out):  # type: ignore[no-untyped-def]
    """out = the parent-frame motion m (6,) seen in the child frame of placement f: (Rᵀ(v − p × ω), Rᵀ ω)."""
    px, py, pz = f[9], f[10], f[11]
    wx, wy, wz = m[3], m[4], m[5]
    vx = m[0] - (py * wz - pz * wy)
    vy = m[1] - (pz * wx - px * wz)
    vz = m[2] - (px * wy - py * wx)
    for r in range(3):
        out[r] = f[r] * vx + f[3 + r] * vy + f[6 + r] * vz
        out[3 + r] = f[r] * wx + f[3 + r] * wy + f[6 + r] * wz


def add_force_to_parent(f, force, out):  # type: ignore[no-untyped-def]
    """out += the child-frame force (6,) in the parent frame of placement f: (R f, R n + p × R f)."""
    fx = f[0] * force[0] + f[1] * force[1] + f[2] * force[2]
    fy = f[3] * force[0] + f[4] * force[1] + f[5] * force[2]
    fz = f[6] * force[0] + f[7] * force[1] + f[8] * force[2]
    px, py, pz = f[9], f[10], f[11]
    out[0] += fx
    out[1] += fy
    out[2] += fz
    for r in range(3):
        out[3 + r] += f[3 * r] * force[3] + f[3 * r + 1] * force[4] + f[3 * r + 2] * force[5]
    out[3] += py * fz - pz * fy
    out[4] += pz * fx - px * fz
    out[5] += px * fy - py * fx


def add_inertia_to_parent(f, inertia, tmp, out):  # type: ignore[no-untyped-def]
    """out (6, 6) += X I Xᵀ, the child-frame spatial inertia I (6, 6, symmetric) in the
    parent frame of placement f (X = [[R, 0], [p̂ R, R]]). With A, B, C the blocks of
    I rotated (R · Rᵀ, into tmp[:6]): [[A, B − A p̂], [(B − A p̂)ᵀ, C + p̂ B + (p̂ B)ᵀ − p̂ A p̂]];
    tmp (9, 6) also holds A p̂ and p̂ B (rows 6-8)."""
    for blk in range(3):  # the blocks A (0, 0), B (0, 1), C (1, 1): Bᵀ is not needed
        bi = 0 if blk < 2 else 3
        bj = 0 if blk == 0 else 3
        for r in range(3):
            for c in range(3):
                tmp[bi + r, bj + c] = (
                    f[3 * r] * inertia[bi, bj + c]
                    + f[3 * r + 1] * inertia[bi + 1, bj + c]
                    + f[3 * r + 2] * inertia[bi + 2, bj + c]
                )
        for r in range(3):  # row r times Rᵀ, in place (the row is read before it is written)
            x0, x1, x2 = tmp[bi + r, bj], tmp[bi + r, bj + 1], tmp[bi + r, bj + 2]
            for c in range(3):
                tmp[bi + r, bj + c] = x0 * f[3 * c] + x1 * f[3 * c + 1] + x2 * f[3 * c + 2]
    px, py, pz = f[9], f[10], f[11]
    for r in range(3):  # A p̂ (row r: the row of A crossed with p) into tmp[6:9, 0:3]
        a0, a1, a2 = tmp[r, 0], tmp[r, 1], tmp[r, 2]
        tmp[6 + r, 0] = a1 * pz - a2 * py
        tmp[6 + r, 1] = a2 * px - a0 * pz
        tmp[6 + r, 2] = a0 * py - a1 * px
    for c in range(3):  # p̂ B (column c: p × B[:, c]) into tmp[6:9, 3:6]
        b0, b1, b2 = tmp[0, 3 + c], tmp[1, 3 + c], tmp[2, 3 + c]
        tmp[6, 3 + c] = py * b2 - pz * b1
        tmp[7, 3 + c] = pz * b0 - px * b2
        tmp[8, 3 + c] = px * b1 - py * b0
    for r in range(3):
        for c in range(3):
            out[r, c] += tmp[r, c]
            corner = tmp[r, 3 + c] - tmp[6 + r, c]
            out[r, 3 + c] += corner
            out[3 + c, r] += corner
    for c in range(3):  # p̂ (A p̂): column c is p × (A p̂)[:, c]
        s0, s1, s2 = tmp[6, c], tmp[7, c], tmp[8, c]
        pap0 = py * s2 - pz * s1
        pap1 = pz * s0 - px * s2
        pap2 = px * s1 - py * s0
        out[3, 3 + c] += tmp[3, 3 + c] + tmp[6, 3 + c] + tmp[6 + c, 3] - pap0
        out[4, 3 + c] += tmp[4, 3 + c] + tmp[7, 3 + c] + tmp[6 + c, 4] - pap1
        out[5, 3 + c] += tmp[5, 3 + c] + tmp[8, 3 + c] + tmp[6 + c, 5] - pap2


def parent_acceleration(chain, i, frames, vec, g0):  # type: ignore[no-untyped-def]
    """vec[i, 4] = body i's parent's acceleration vec[parent, 4] seen in body i's frame;
    for the base, its acceleration against gravity, (0, 0, g0, 0, 0, 0) (g0 m/s² along
    −z, as a fictitious upward acceleration)."""
    f = frames[i]
    a = vec[i, 4]
    par = int(chain[i, _PARENT])
    if par >= 0:
        motion_in_child(f, vec[par, 4], a)
    else:
        for r in range(3):
            a[r] = f[6 + r] * g0
            a[3 + r] = 0.0


def body_velocities(chain, qd, frames, vec):  # type: ignore[no-untyped-def]
    """vec[i, 0] = body i's spatial velocity (6,) in its frame, for the placements in
    ``frames`` and joint rates qd; vec[i, 1] its bias acceleration v × (S q̇_i)."""
    for i in range(chain.shape[0]):
        row = chain[i]
        v = vec[i, 0]
        par = int(row[_PARENT])
        if par >= 0:
            motion_in_child(frames[i], vec[par, 0], v)
        else:
            for r in range(6):
                v[r] = 0.0
        sx, sy, sz = row[_AXIS] * qd[i], row[_AXIS + 1] * qd[i], row[_AXIS + 2] * qd[i]
        c = vec[i, 1]
        if row[_PRISMATIC] != 0.0:  # v_J = (a q̇, 0): v × v_J = (ω × a q̇, 0)
            v[0] += sx
            v[1] += sy
            v[2] += sz
            c[0] = v[4] * sz - v[5] * sy
            c[1] = v[5] * sx - v[3] * sz
            c[2] = v[3] * sy - v[4] * sx
            c[3] = 0.0
            c[4] = 0.0
            c[5] = 0.0
        else:  # v_J = (0, a q̇): v × v_J = (v × a q̇, ω × a q̇)
            v[3] += sx
            v[4] += sy
            v[5] += sz
            c[0] = v[1] * sz - v[2] * sy
            c[1] = v[2] * sx - v[0] * sz
            c[2] = v[0] * sy - v[1] * sx
            c[3] = v[4] * sz - v[5] * sy
            c[4] = v[5] * sx - v[3] * sz
            c[5] = v[3] * sy - v[4] * sx


def subspace_dot(row, x):  # type: ignore[no-untyped-def]
    """Sᵀ x of the joint of packed ``row`` for a 6-vector x: a · x_v (prismatic) or a · x_ω."""
    k = 0 if row[_PRISMATIC] != 0.0 else 3
    return row[_AXIS] * x[k] + row[_AXIS + 1] * x[k + 1] + row[_AXIS + 2] * x[k + 2]


def chain_aba(chain, q, qd, tau, g0, frames, vec, art, tmp, out):  # type: ignore[no-untyped-def]
    """q̈ (n,) into ``out`` of one arm at (q, q̇) under joint forces τ (n,) and gravity
    g0 m/s², by the articulated-body algorithm (three passes over the tree). Scratch:
    frames (n, 12), vec (n, 6, 6), art (n, 6, 6), tmp (9, 6)."""
    n = chain.shape[0]
    joint_frames(chain, q, frames)
    body_velocities(chain, qd, frames, vec)
    for i in range(n):  # articulated inertia := the body's; bias force := v ×* (I v)
        row = chain[i]
        v = vec[i, 0]
        hm = vec[i, 3]  # momentum I v (U's place, free until the second pass)
        for r in range(6):
            s = 0.0
            for k in range(6):
                x = row[_INERTIA + 6 * r + k]
                art[i, r, k] = x
                s += x * v[k]
            hm[r] = s
        bias = vec[i, 2]
        bias[0] = v[4] * hm[2] - v[5] * hm[1]
        bias[1] = v[5] * hm[0] - v[3] * hm[2]
        bias[2] = v[3] * hm[1] - v[4] * hm[0]
        bias[3] = v[4] * hm[5] - v[5] * hm[4] + v[1] * hm[2] - v[2] * hm[1]
        bias[4] = v[5] * hm[3] - v[3] * hm[5] + v[2] * hm[0] - v[0] * hm[2]
        bias[5] = v[3] * hm[4] - v[4] * hm[3] + v[0] * hm[1] - v[1] * hm[0]
    for i in range(n - 1, -1, -1):  # U = I^A S, D = Sᵀ U (+ armature), u = τ − Sᵀ p^A
        row = chain[i]
        ia = art[i]
        U = vec[i, 3]
        k = 0 if row[_PRISMATIC] != 0.0 else 3
        ax, ay, az = row[_AXIS], row[_AXIS + 1], row[_AXIS + 2]
        for r in range(6):
            U[r] = ia[r, k] * ax + ia[r, k + 1] * ay + ia[r, k + 2] * az
        D = subspace_dot(row, U) + row[_ARMATURE]
        u = tau[i] - subspace_dot(row, vec[i, 2])
        vec[i, 5, 0] = D
        vec[i, 5, 1] = u
        par = int(row[_PARENT])
        if par >= 0:  # hand I^A − U Uᵀ/D and p^A + I^a c + U u/D to the parent
            c = vec[i, 1]
            pa = vec[i, 2]
            ud = u / D
            for r in range(6):
                scaled = U[r] / D
                for k2 in range(6):
                    ia[r, k2] -= scaled * U[k2]
            for r in range(6):
                s = pa[r] + U[r] * ud
                for k2 in range(6):
                    s += ia[r, k2] * c[k2]
                pa[r] = s
            add_inertia_to_parent(frames[i], ia, tmp, art[par])
            add_force_to_parent(frames[i], pa, vec[par, 2])
    for i in range(n):  # a = X a_parent + c, q̈ = (u − Uᵀ a)/D, a += S q̈
        row = chain[i]
        # parent_acceleration written out: as a call per joint it cost 25% of the ABA (measured)
        a = vec[i, 4]
        par = int(row[_PARENT])
        if par >= 0:
            motion_in_child(frames[i], vec[par, 4], a)
        else:
            for r in range(3):
                a[r] = frames[i][6 + r] * g0
                a[3 + r] = 0.0
        c = vec[i, 1]
        U = vec[i, 3]
        s = 0.0
        for r in range(6):
            a[r] += c[r]
            s += U[r] * a[r]
        qdd = (vec[i, 5, 1] - s) / vec[i, 5, 0]
        out[i] = qdd
        k = 0 if row[_PRISMATIC] != 0.0 else 3
        a[k] += row[_AXIS] * qdd
        a[k + 1] += row[_AXIS + 1] * qdd
        a[k + 2] += row[_AXIS + 2] * qdd


def chain_gravity(chain, q, g0, frames, vec, out):  # type: ignore[no-untyped-def]
    """g(q) (n,) into ``out``: the joint forces that hold one arm still at q under
    gravity g0 m/s² (recursive Newton–Euler at q̇ = q̈ = 0). Scratch: frames (n, 12), vec (n, 6, 6)."""
    n = chain.shape[0]
    joint_frames(chain, q, frames)
    for i in range(n):
        row = chain[i]
        parent_acceleration(chain, i, frames, vec, g0)
        a = vec[i, 4]
        force = vec[i, 2]
        for r in range(6):
            s = 0.0
            for k in range(6):
                s += row[_INERTIA + 6 * r + k] * a[k]
            force[r] = s
    for i in range(n - 1, -1, -1):
        row = chain[i]
        out[i] = subspace_dot(row, vec[i, 2])
        par = int(row[_PARENT])
        if par >= 0:
            add_force_to_parent(frames[i], vec[i, 2], vec[par, 2])


def chain_energy(chain, q, qd, g0, frames, vec, world):  # type: ignore[no-untyped-def]
    """(kinetic ½ Σ vᵢᵀ Iᵢ vᵢ + ½ Σ armatureᵢ q̇ᵢ², potential Σ mᵢ g0 zᵢ of the centres of
    mass) J of one arm, base origin at height 0: the energy the ABA's dynamics conserve
    without torque, ½ q̇ᵀ M q̇ + V with the armature on M's diagonal.
    Scratch: frames, world (n, 12), vec (n, 6, 6)."""
    n = chain.shape[0]
    joint_frames(chain, q, frames)
    body_velocities(chain, qd, frames, vec)
    kinetic = 0.0
    potential = 0.0
    for i in range(n):
        row = chain[i]
        f = frames[i]
        w = world[i]
        par = int(row[_PARENT])
        for r in range(3):  # world placement: oR = oR_parent R, op = op_parent + oR_parent p
            for c in range(3):
                if par >= 0:
                    pw = world[par]
                    w[3 * r + c] = pw[3 * r] * f[c] + pw[3 * r + 1] * f[3 + c] + pw[3 * r + 2] * f[6 + c]
                else:
                    w[3 * r + c] = f[3 * r + c]
            if par >= 0:
                pw = world[par]
                w[9 + r] = pw[9 + r] + pw[3 * r] * f[9] + pw[3 * r + 1] * f[10] + pw[3 * r + 2] * f[11]
            else:
                w[9 + r] = f[9 + r]
        z = w[11] + w[6] * row[_COM] + w[7] * row[_COM + 1] + w[8] * row[_COM + 2]
        potential += row[_MASS] * g0 * z
        v = vec[i, 0]
        for r in range(6):
            s = 0.0
            for k in range(6):
                s += row[_INERTIA + 6 * r + k] * v[k]
            kinetic += 0.5 * v[r] * s
        kinetic += 0.5 * row[_ARMATURE] * qd[i] * qd[i]
    return kinetic, potential


def scratch(n):  # type: ignore[no-untyped-def]
    """The work arrays of the one-arm functions for n joints: (frames (n, 12), vec
    (n, 6, 6), art (n, 6, 6), tmp (9, 6), RK4 states (11, n), world frames (n, 12))."""
    return (np.zeros((n, 12)), np.zeros((n, 6, 6)), np.zeros((n, 6, 6)), np.zeros((9, 6)),
            np.zeros((11, n)), np.zeros((n, 12)))  # fmt: skip


# ----------------------------------------------------------------------------- batches


def rk4_chain(chain, q, qd, tau, scale, g0, h, substeps, friction, work, q_out, qd_out):  # type: ignore[no-untyped-def]
    """``substeps`` RK4 steps of h s of one arm under joint forces τ (n,) held, in the
    stages of :func:`sync_env.integrator.rk4_zoh`, into q_out, qd_out (n,): each stage's
    q̈ is that of the chain with every inertia × ``scale``, ABA((τ − c ⊙ q̇)/scale) with
    viscous ``friction`` c (n,) N·m·s/rad, or ABA(τ/scale) for None. ``work`` is
    :func:`scratch`'s."""
    frames, vec, art, tmp, st = work[0], work[1], work[2], work[3], work[4]
    t, k1, k2, k3, k4, xq = st[0], st[1], st[2], st[3], st[4], st[5]
    yq, yv, k2q, k3q, k4q = st[6], st[7], st[8], st[9], st[10]
    n = q.shape[0]
    for i in range(n):
        yq[i] = q[i]
        yv[i] = qd[i]
    # the stages written out, as rk4_planar's: a stage function with its many array
    # arguments cost 10% of the step (measured)
    for _ in range(substeps):
        for i in range(n):
            t[i] = (tau[i] if friction is None else tau[i] - friction[i] * yv[i]) / scale
        chain_aba(chain, yq, yv, t, g0, frames, vec, art, tmp, k1)
        for i in range(n):
            xq[i] = yq[i] + 0.5 * h * yv[i]
            k2q[i] = yv[i] + 0.5 * h * k1[i]
            t[i] = (tau[i] if friction is None else tau[i] - friction[i] * k2q[i]) / scale
        chain_aba(chain, xq, k2q, t, g0, frames, vec, art, tmp, k2)
        for i in range(n):
            xq[i] = yq[i] + 0.5 * h * k2q[i]
            k3q[i] = yv[i] + 0.5 * h * k2[i]
            t[i] = (tau[i] if friction is None else tau[i] - friction[i] * k3q[i]) / scale
        chain_aba(chain, xq, k3q, t, g0, frames, vec, art, tmp, k3)
        for i in range(n):
            xq[i] = yq[i] + h * k3q[i]
            k4q[i] = yv[i] + h * k3[i]
            t[i] = (tau[i] if friction is None else tau[i] - friction[i] * k4q[i]) / scale
        chain_aba(chain, xq, k4q, t, g0, frames, vec, art, tmp, k4)
        chain_advance.rk4_update(yq, yv, k1, k2, k3, k4, k2q, k3q, k4q, h, q_out, qd_out)


def advance_chain(  # type: ignore[no-untyped-def]
    chain, q, qd, tau, external, limit, params, h, substeps, speed_bound, position_bound, q_out, qd_out,
    applied, clipped, out, friction=None,
):  # fmt: skip
    """One control period of every arm of the packed ``chain``: the contract of
    :func:`sync_env.kernels.advance_two_link` (clip to the per-joint ``limit`` (n,),
    external torques, RK4, divergence flags) for joint arrays (B, m, n) and params
    (1 or B, m, 2) = (mass scale, g0 m/s²) per arm (:class:`sync_env.urdf_model.URDFParams`);
    ``friction`` (n,) N·m·s/rad or None adds viscous joint friction inside the RK4 stages."""
    n = q.shape[2]
    shared = params.shape[0] == 1
    work = scratch(n)
    t = np.empty(n)
    for b in range(q.shape[0]):
        p = params[0] if shared else params[b]
        bad = False
        for i in range(q.shape[1]):
            clipped[b, i] = chain_advance.clip_arm_torque(tau, external, limit, b, i, applied, t)
            rk4_chain(chain, q[b, i], qd[b, i], t, p[i, 0], p[i, 1], h, substeps, friction, work,
                      q_out[b, i], qd_out[b, i])  # fmt: skip
            ok = chain_advance.within_bounds(q_out[b, i], qd_out[b, i], position_bound, speed_bound)
            bad = bad or not ok
        out[b] = bad


def gravity_arms(chain, q, params, out):  # type: ignore[no-untyped-def]
    """out (B, m, n) = scale · g(q) of every arm, q (B, m, n), params (1 or B, m, 2) =
    (mass scale, g0 m/s²): :meth:`sync_env.urdf_model.URDFModel.gravity`."""
    n = q.shape[2]
    shared = params.shape[0] == 1
    work = scratch(n)
    frames, vec = work[0], work[1]
    for b in range(q.shape[0]):
        p = params[0] if shared else params[b]
        for i in range(q.shape[1]):
            chain_gravity(chain, q[b, i], p[i, 1], frames, vec, out[b, i])
            for k in range(n):
                out[b, i, k] *= p[i, 0]


_ONE_ARM = (
    joint_frames, motion_in_child, add_force_to_parent, add_inertia_to_parent, parent_acceleration,
    body_velocities, subspace_dot, chain_aba, chain_gravity, chain_energy, scratch, rk4_chain,
)  # fmt: skip


@functools.cache
def compiled() -> Any:
    """(advance, gravity): :func:`advance_chain` and :func:`gravity_arms` compiled, or
    None without numba."""
    return chain_advance.compile_model_kernels(sys.modules[__name__], _ONE_ARM, (advance_chain, gravity_arms))


__all__ = [
    "PACKED_WIDTH",
    "Chain",
    "advance_chain",
    "chain_aba",
    "chain_energy",
    "chain_gravity",
    "compiled",
    "gravity_arms",
    "scratch",
]
