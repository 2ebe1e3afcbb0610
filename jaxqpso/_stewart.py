"""A 6-UPS Stewart-Gough platform with prismatic driving limbs, and a helical target motion.

Why one long file: inverse and forward kinematics, limb rates and the helix share one
geometry and its conventions, which are stated once below.

The paper's Example 3 (Section 4.2, Figures 9-17) plans the driving limbs of a 4SPRR-SPR parallel
robot whose geometry is not published. This module stands in a fully specified parallel robot with
prismatic driving limbs, a 6-UPS Stewart-Gough platform, so that the pipeline target pose ->
inverse kinematics -> limb samples -> planning -> forward kinematics -> pose error can be run and
checked end to end.

Geometry (defaults of :func:`stewart_platform`, a machine-tool-size hexapod, lengths in mm):

- The base joints B_i (universal joints) lie on a circle of radius ``base_radius`` = 500 mm in
  the base plane z = 0, in three pairs centred at 0, 120 and 240 degrees; the two joints of a
  pair sit at -/+ ``base_half_angle`` = 15 degrees from the pair's centre, so the base angles are
  (-15, 15, 105, 135, 225, 255) degrees.
- The platform joints P_i (spherical joints) lie on a circle of radius ``platform_radius`` =
  300 mm in the platform plane z' = 0 of the platform frame, in three pairs centred at 60, 180 and
  300 degrees, -/+ ``platform_half_angle`` = 10 degrees from the centre.
- Limb i joins B_i to the platform joint of the neighbouring pair that lies closest to it: the
  platform angles in limb order are (-50, 50, 70, 170, 190, 290) degrees. Every limb is therefore
  inclined, which keeps the platform away from the singular "aligned" configuration.
- Home pose: platform frame parallel to the base frame at height ``home_height`` = 600 mm above
  the base centre. There all six limbs have the same length, about 674.0 mm.

Pose convention: a pose is an array (..., 6) = (x, y, z, roll, pitch, yaw): the position of the
platform frame's origin in the base frame (mm), then roll-pitch-yaw angles (rad) with
R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (rotations about the fixed base axes x, then y, then z). A
platform joint then sits at ``position + R @ P_i`` in the base frame. Roll-pitch-yaw is singular
at pitch = +-90 degrees, far outside a hexapod's workspace.

All functions take leading batch axes, work in float32 and float64 and run under ``jax.jit`` and
``jax.vmap``. Derivatives of the limb lengths come from ``jax.jvp`` (exact, forward mode), never
from finite differences.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp


class StewartPlatform(NamedTuple):
    """Joint positions of a 6-UPS platform (see the module docstring for the convention).

    Attributes:
      base_joints: B_i in the base frame, shape (6, 3), mm.
      platform_joints: P_i in the platform frame, shape (6, 3), mm.
      home_pose: the nominal pose, shape (6,): platform parallel to the base at the home height.
    """

    base_joints: jax.Array
    platform_joints: jax.Array
    home_pose: jax.Array


def _joint_circle(radius: float, centres_deg: tuple[float, ...], half_angle_deg: float, dtype):
    angles = []
    for c in centres_deg:
        angles += [c - half_angle_deg, c + half_angle_deg]
    angles = jnp.deg2rad(jnp.asarray(angles, dtype))
    return jnp.stack(
        [radius * jnp.cos(angles), radius * jnp.sin(angles), jnp.zeros_like(angles)], axis=-1
    )


def stewart_platform(
    base_radius: float = 500.0,
    platform_radius: float = 300.0,
    home_height: float = 600.0,
    base_half_angle: float = 15.0,
    platform_half_angle: float = 10.0,
    dtype=None,
) -> StewartPlatform:
    """A 6-UPS platform with pairs of joints on two circles (mm and degrees).

    Args:
      base_radius: radius of the base joint circle, mm (> 0).
      platform_radius: radius of the platform joint circle, mm (> 0).
      home_height: height of the platform frame above the base at the home pose, mm (> 0).
      base_half_angle: half the angular spacing of a base joint pair, degrees, in (0, 60).
      platform_half_angle: half the angular spacing of a platform joint pair, degrees, in (0, 60).
      dtype: floating dtype of the arrays (default: float64 if enabled, else float32).

    Returns:
      The geometry as a :class:`StewartPlatform`.

    >>> robot = stewart_platform()
    >>> robot.base_joints.shape, robot.platform_joints.shape
    ((6, 3), (6, 3))
    >>> round(float(stewart_ik(robot, robot.home_pose)[0]), 1)
    674.0
    """
    for name, value in (
        ("base_radius", base_radius),
        ("platform_radius", platform_radius),
        ("home_height", home_height),
    ):
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value}")
    for name, value in (
        ("base_half_angle", base_half_angle),
        ("platform_half_angle", platform_half_angle),
    ):
        if not 0 < value < 60:
            raise ValueError(f"{name} must lie in (0, 60) degrees, got {value}")
    dtype = jnp.dtype(dtype) if dtype is not None else jnp.zeros(()).dtype
    base = _joint_circle(base_radius, (0.0, 120.0, 240.0), base_half_angle, dtype)
    # Platform pairs are centred between the base pairs; rolling the joints by one pairs each
    # base joint with the nearest joint of a neighbouring platform pair (inclined limbs).
    platform = jnp.roll(
        _joint_circle(platform_radius, (60.0, 180.0, 300.0), platform_half_angle, dtype),
        1,
        axis=0,
    )
    home = jnp.asarray([0.0, 0.0, home_height, 0.0, 0.0, 0.0], dtype)
    return StewartPlatform(base, platform, home)


def _check_last(name: str, x: jax.Array, size: int) -> None:
    if jnp.ndim(x) < 1 or jnp.shape(x)[-1] != size:
        raise ValueError(f"{name} must have shape (..., {size}), got {jnp.shape(x)}")


def rotation_matrix(rpy: jax.Array) -> jax.Array:
    """R = Rz(yaw) Ry(pitch) Rx(roll) from roll-pitch-yaw angles.

    Args:
      rpy: angles (..., 3) in rad.

    Returns:
      Rotation matrices (..., 3, 3).

    >>> import jax.numpy as jnp
    >>> bool(jnp.allclose(rotation_matrix(jnp.asarray([0.0, 0.0, jnp.pi / 2])) @ jnp.eye(3)[0],
    ...                   jnp.eye(3)[1], atol=1e-6))  # yaw turns x into y
    True
    """
    rpy = jnp.asarray(rpy)
    _check_last("rpy", rpy, 3)
    cr, cp, cy = (jnp.cos(rpy[..., i]) for i in range(3))
    sr, sp, sy = (jnp.sin(rpy[..., i]) for i in range(3))
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


def _lead(x: jax.Array, ndim: int) -> jax.Array:
    # Explicit leading unit axes: the test suite runs with rank promotion as an error.
    return jnp.reshape(x, (1,) * (ndim - jnp.ndim(x)) + jnp.shape(x))


def limb_vectors(robot: StewartPlatform, pose: jax.Array) -> jax.Array:
    """Limb vectors position + R P_i - B_i in the base frame.

    Args:
      robot: the geometry.
      pose: poses (..., 6).

    Returns:
      Vectors (..., 6, 3) from each base joint to its platform joint, mm.
    """
    pose = jnp.asarray(pose)
    _check_last("pose", pose, 6)
    rot = rotation_matrix(pose[..., 3:])
    ndim = pose.ndim + 1
    platform = _lead(robot.platform_joints.astype(pose.dtype), ndim)
    base = _lead(robot.base_joints.astype(pose.dtype), ndim)
    joints = jnp.einsum("...ij,...kj->...ki", rot, platform)
    return pose[..., None, :3] + joints - base


@jax.jit
def stewart_ik(robot: StewartPlatform, pose: jax.Array) -> jax.Array:
    """Inverse kinematics: the six limb lengths L_i = |position + R P_i - B_i| of a pose.

    Args:
      robot: the geometry.
      pose: poses (..., 6) = (x, y, z [mm], roll, pitch, yaw [rad]).

    Returns:
      Limb lengths (..., 6), mm.

    >>> import jax.numpy as jnp
    >>> robot = stewart_platform()
    >>> lengths = stewart_ik(robot, jnp.stack([robot.home_pose, robot.home_pose]))
    >>> lengths.shape
    (2, 6)
    """
    d = limb_vectors(robot, pose)
    return jnp.sqrt(jnp.sum(d * d, axis=-1))


@jax.jit
def stewart_limb_rates(
    robot: StewartPlatform, pose: jax.Array, pose_dot: jax.Array, pose_ddot: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Limb lengths, velocities and accelerations from a pose and its first two time derivatives.

    Along the curve q(s) = pose + s pose_dot + s^2/2 pose_ddot, the limb lengths
    L(s) = IK(q(s)) have L'(0) = J pose_dot and L''(0) = J pose_ddot + d^2 IK[pose_dot, pose_dot],
    which are exactly the limb velocity and acceleration of any motion with these derivatives.
    Both come from nested ``jax.jvp`` (forward mode, exact to rounding).

    Args:
      robot: the geometry.
      pose, pose_dot, pose_ddot: the pose (..., 6) and its time derivatives (..., 6), with the
        units of a pose per s and per s^2 (roll-pitch-yaw rates, not angular velocities).

    Returns:
      (lengths, velocities, accelerations), each (..., 6), in mm, mm/s, mm/s^2.

    >>> import jax.numpy as jnp
    >>> robot = stewart_platform()
    >>> up = jnp.asarray([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])  # 10 mm/s straight up
    >>> lengths, vel, acc = stewart_limb_rates(robot, robot.home_pose, up, jnp.zeros(6))
    >>> bool(jnp.allclose(vel, 10.0 * 600.0 / lengths))  # L' = z z' / L
    True
    """
    pose, pose_dot, pose_ddot = jnp.broadcast_arrays(
        jnp.asarray(pose), jnp.asarray(pose_dot), jnp.asarray(pose_ddot)
    )
    _check_last("pose", pose, 6)

    def along(s):
        return stewart_ik(robot, pose + s * pose_dot + (0.5 * s * s) * pose_ddot)

    def first(s):
        return jax.jvp(along, (s,), (jnp.ones_like(s),))

    zero = jnp.zeros((), pose.dtype)
    (lengths, vel), (_, acc) = jax.jvp(first, (zero,), (jnp.ones_like(zero),))
    return lengths, vel, acc


class FKResult(NamedTuple):
    """Result of :func:`stewart_fk`.

    Attributes:
      pose: the solution (..., 6).
      residual: max_i |IK(pose)_i - lengths_i| (...,), mm.
      converged: residual <= tol (...,), bool.
    """

    pose: jax.Array
    residual: jax.Array
    converged: jax.Array


@functools.partial(jax.jit, static_argnames=("num_iters", "tol"))
def stewart_fk(
    robot: StewartPlatform,
    lengths: jax.Array,
    initial_pose: jax.Array | None = None,
    *,
    num_iters: int = 12,
    tol: float | None = None,
) -> FKResult:
    """Forward kinematics: the pose with the given limb lengths, by batched Newton iterations.

    Solves IK(q) = lengths for q (6 equations, 6 unknowns) with a fixed number of Newton steps
    q <- q - J(q)^{-1} (IK(q) - lengths), J = d IK / d q from ``jax.jacfwd``. Once a pose meets
    the tolerance it is frozen, so extra iterations do not add rounding noise. Newton converges
    quadratically from the home pose anywhere in the usual workspace (tens of mm, a few degrees
    to about 20 degrees); the ``converged`` flag reports where it did not.

    Args:
      robot: the geometry.
      lengths: limb lengths (..., 6), mm.
      initial_pose: the starting guess, broadcastable to (..., 6); default the home pose. A nearby
        pose (the previous sample of a path) converges in fewer steps.
      num_iters: number of Newton steps (static).
      tol: residual tolerance in mm (static); default 64 eps max(lengths), about 5e-3 mm in
        float32 and 9e-12 mm in float64 for this robot.

    Returns:
      An :class:`FKResult`.

    >>> import jax.numpy as jnp
    >>> robot = stewart_platform()
    >>> target = jnp.asarray([10.0, -5.0, 620.0, 0.02, -0.01, 0.05])
    >>> result = stewart_fk(robot, stewart_ik(robot, target))
    >>> bool(result.converged), bool(jnp.allclose(result.pose, target, atol=1e-3))
    (True, True)
    """
    lengths = jnp.asarray(lengths)
    _check_last("lengths", lengths, 6)
    if not jnp.issubdtype(lengths.dtype, jnp.floating):
        lengths = lengths.astype(jnp.zeros(()).dtype)
    dtype = lengths.dtype
    if initial_pose is None:
        initial_pose = robot.home_pose
    initial_pose = jnp.asarray(initial_pose, dtype)
    _check_last("initial_pose", initial_pose, 6)
    if num_iters < 1:
        raise ValueError(f"num_iters must be >= 1, got {num_iters}")
    batch = jnp.broadcast_shapes(lengths.shape[:-1], initial_pose.shape[:-1])
    lengths = jnp.broadcast_to(lengths, (*batch, 6))
    pose0 = jnp.broadcast_to(initial_pose, (*batch, 6))
    if tol is None:
        tol_arr = 64 * jnp.finfo(dtype).eps * jnp.max(jnp.abs(lengths), axis=-1)
    else:
        tol_arr = jnp.full(batch, tol, dtype)

    def residual_fn(q, target):
        return stewart_ik(robot, q) - target

    jac_fn = jax.jacfwd(residual_fn)

    def newton_one(q, target, tol_one):
        def step(_, q):
            r = residual_fn(q, target)
            done = jnp.max(jnp.abs(r)) <= tol_one
            dq = jnp.linalg.solve(jac_fn(q, target), r)
            return jnp.where(done, q, q - dq)

        q = jax.lax.fori_loop(0, num_iters, step, q)
        res = jnp.max(jnp.abs(residual_fn(q, target)))
        # A non-finite residual (Newton left the workspace) is reported, not hidden.
        converged = jnp.isfinite(res) & (res <= tol_one)
        return q, res, converged

    flat = (
        pose0.reshape(-1, 6),
        lengths.reshape(-1, 6),
        jnp.broadcast_to(tol_arr, batch).reshape(-1),
    )
    q, res, ok = jax.vmap(newton_one)(*flat)
    return FKResult(q.reshape(*batch, 6), res.reshape(batch), ok.reshape(batch))


@jax.jit
def pose_error(pose: jax.Array, reference: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Position and orientation error between two poses.

    The orientation error is the angle of the relative rotation R_ref^T R, from
    atan2(|vee(E - E^T)| / 2, (trace E - 1) / 2), which stays accurate for tiny angles (an arccos
    of the trace would lose half the digits).

    Args:
      pose, reference: poses (..., 6), broadcastable.

    Returns:
      (position_error (...,) in mm, orientation_error (...,) in rad).

    >>> import jax.numpy as jnp
    >>> a = jnp.asarray([0.0, 0.0, 600.0, 0.0, 0.0, 0.0])
    >>> b = jnp.asarray([3.0, 4.0, 600.0, 0.0, 0.0, 1e-6])
    >>> [round(float(e), 9) for e in pose_error(b, a)]
    [5.0, 1e-06]
    """
    pose, reference = jnp.broadcast_arrays(jnp.asarray(pose), jnp.asarray(reference))
    _check_last("pose", pose, 6)
    position = jnp.linalg.norm(pose[..., :3] - reference[..., :3], axis=-1)
    rel = jnp.einsum(
        "...ji,...jk->...ik", rotation_matrix(reference[..., 3:]), rotation_matrix(pose[..., 3:])
    )
    vee = jnp.stack(
        [
            rel[..., 2, 1] - rel[..., 1, 2],
            rel[..., 0, 2] - rel[..., 2, 0],
            rel[..., 1, 0] - rel[..., 0, 1],
        ],
        axis=-1,
    )
    sin = 0.5 * jnp.linalg.norm(vee, axis=-1)
    cos = 0.5 * (jnp.trace(rel, axis1=-2, axis2=-1) - 1)
    return position, jnp.arctan2(sin, cos)


class HelixMotion(NamedTuple):
    """Parameters of the helical target motion of the platform (paper, Figure 10).

    Attributes:
      centre: helix axis position (x, y) and start height z, shape (3,), mm.
      radius: helix radius, mm.
      turns: number of turns.
      rise: height gained over the motion, mm.
      duration: motion time T, s.
      amplitude: roll, pitch, yaw oscillation amplitudes, shape (3,), rad.
      cycles: number of orientation oscillation cycles over the motion.
    """

    centre: jax.Array
    radius: jax.Array
    turns: jax.Array
    rise: jax.Array
    duration: jax.Array
    amplitude: jax.Array
    cycles: jax.Array


def helix_motion(
    radius: float = 50.0,
    turns: float = 2.0,
    rise: float = 100.0,
    duration: float = 10.0,
    start_height: float = 550.0,
    amplitude: tuple[float, float, float] = (0.03, 0.03, 0.05),
    cycles: float = 2.0,
    dtype=None,
) -> HelixMotion:
    """The default target: a 50 mm helix of 2 turns rising 100 mm in 10 s, tilting a few degrees.

    Args:
      radius, turns, rise, duration, start_height: the helix (mm, turns, mm, s, mm). The helix
        axis is the base's z axis; the platform rises from ``start_height`` to
        ``start_height + rise`` (550 mm to 650 mm by default, about the 600 mm home height).
      amplitude: roll, pitch, yaw amplitudes (rad); default 1.7, 1.7 and 2.9 degrees.
      cycles: orientation oscillation cycles over the motion.
      dtype: floating dtype (default: float64 if enabled, else float32).

    Returns:
      A :class:`HelixMotion` of arrays with an explicit dtype.

    >>> motion = helix_motion()
    >>> float(motion.duration)
    10.0
    """
    if not duration > 0:
        raise ValueError(f"duration must be > 0, got {duration}")
    if not radius >= 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    dtype = jnp.dtype(dtype) if dtype is not None else jnp.zeros(()).dtype
    return HelixMotion(
        centre=jnp.asarray([0.0, 0.0, start_height], dtype),
        radius=jnp.asarray(radius, dtype),
        turns=jnp.asarray(turns, dtype),
        rise=jnp.asarray(rise, dtype),
        duration=jnp.asarray(duration, dtype),
        amplitude=jnp.asarray(amplitude, dtype),
        cycles=jnp.asarray(cycles, dtype),
    )


@jax.jit
def helix_pose(motion: HelixMotion, t: jax.Array) -> jax.Array:
    """The target pose at times t: a helix with oscillating roll, pitch and yaw.

    The path parameter follows the quintic time law s(u) = 10u^3 - 15u^4 + 6u^5, u = t/T, so the
    platform starts and stops at rest (zero velocity and acceleration), as a machine's continuous
    path does; the paper does not give its time law. With phi = 2 pi turns s and
    psi = 2 pi cycles s:

    x = cx + r cos(phi), y = cy + r sin(phi), z = cz + rise s,
    roll = A_r sin(psi), pitch = A_p (cos(psi) - 1), yaw = A_y sin(psi),

    so the platform starts level at (cx + r, cy, cz).

    Every term is a smooth function of t, so exact derivatives of any order come from
    ``jax.jvp`` (see :func:`helix_derivatives`).

    Args:
      motion: the parameters.
      t: times (...,), s, in [0, T] (the law is also defined, and smooth, outside).

    Returns:
      Poses (..., 6).

    >>> import jax.numpy as jnp
    >>> motion = helix_motion()
    >>> helix_pose(motion, jnp.asarray([0.0, 10.0]))[:, :3].round(2).tolist()
    [[50.0, 0.0, 550.0], [50.0, 0.0, 650.0]]
    """
    t = jnp.asarray(t, motion.duration.dtype)
    u = t / motion.duration
    s = u * u * u * (10 + u * (-15 + 6 * u))
    phi = (2 * math.pi) * motion.turns * s
    psi = (2 * math.pi) * motion.cycles * s
    c = motion.centre
    amp = motion.amplitude
    return jnp.stack(
        [
            c[0] + motion.radius * jnp.cos(phi),
            c[1] + motion.radius * jnp.sin(phi),
            c[2] + motion.rise * s,
            amp[0] * jnp.sin(psi),
            amp[1] * (jnp.cos(psi) - 1),
            amp[2] * jnp.sin(psi),
        ],
        axis=-1,
    )


@jax.jit
def helix_derivatives(motion: HelixMotion, t: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Target pose and its exact first and second time derivatives, by nested ``jax.jvp``.

    Args:
      motion: the parameters.
      t: times (...,), s.

    Returns:
      (pose, pose_dot, pose_ddot), each (..., 6).
    """
    t = jnp.asarray(t, motion.duration.dtype)

    def first(t):
        return jax.jvp(lambda t: helix_pose(motion, t), (t,), (jnp.ones_like(t),))

    (pose, pose_dot), (_, pose_ddot) = jax.jvp(first, (t,), (jnp.ones_like(t),))
    return pose, pose_dot, pose_ddot


@jax.jit
def helix_limb_motion(
    robot: StewartPlatform, motion: HelixMotion, t: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Exact limb lengths, velocities, accelerations and jerks along the target motion.

    L(t) = IK(helix_pose(t)) differentiated three times in t by nested ``jax.jvp``; these are the
    via states given to the planner and the reference the planned limbs are measured against.

    Args:
      robot: the geometry.
      motion: the target motion.
      t: times (...,), s.

    Returns:
      (lengths, velocities, accelerations, jerks), each (..., 6), in mm, mm/s, mm/s^2, mm/s^3.

    >>> import jax.numpy as jnp
    >>> robot, motion = stewart_platform(), helix_motion()
    >>> lengths, vel, acc, jerk = helix_limb_motion(robot, motion, jnp.zeros(3))
    >>> float(jnp.max(jnp.abs(vel))), float(jnp.max(jnp.abs(acc)))  # at rest at t = 0
    (0.0, 0.0)
    """
    t = jnp.asarray(t, motion.duration.dtype)

    def f0(t):
        return stewart_ik(robot, helix_pose(motion, t))

    def f1(t):
        return jax.jvp(f0, (t,), (jnp.ones_like(t),))

    def f2(t):
        return jax.jvp(f1, (t,), (jnp.ones_like(t),))

    ((lengths, vel), (_, acc)), ((_, _), (_, jerk)) = jax.jvp(f2, (t,), (jnp.ones_like(t),))
    return lengths, vel, acc, jerk
