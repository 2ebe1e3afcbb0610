"""Tests of the 6-UPS Stewart-Gough platform: IK, jvp limb rates, Newton FK, the helix target."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxqpso._stewart import (
    helix_derivatives,
    helix_limb_motion,
    helix_motion,
    helix_pose,
    pose_error,
    rotation_matrix,
    stewart_fk,
    stewart_ik,
    stewart_limb_rates,
    stewart_platform,
)


def random_poses(seed, n, dtype):
    """Poses in the workspace: +-60 mm in x, y; 540-660 mm high; +-0.15 rad (8.6 degrees)."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform([-60, -60, 540], [60, 60, 660], size=(n, 3))
    ang = rng.uniform(-0.15, 0.15, size=(n, 3))
    return jnp.asarray(np.concatenate([pos, ang], axis=1), dtype)


def test_home_lengths_by_hand():
    # Law of cosines in the base plane: base joint at -15 deg (r = 500), its platform joint at
    # -50 deg (r = 300), 35 degrees apart; then Pythagoras with the 600 mm home height.
    robot = stewart_platform()
    horizontal2 = 500.0**2 + 300.0**2 - 2 * 500.0 * 300.0 * math.cos(math.radians(35.0))
    expected = math.sqrt(horizontal2 + 600.0**2)
    np.testing.assert_allclose(stewart_ik(robot, robot.home_pose), expected, rtol=1e-6)


def test_rotation_matrix_orthonormal_and_order(x64):
    rpy = random_poses(0, 50, jnp.float64)[:, 3:]
    rot = rotation_matrix(rpy)
    np.testing.assert_allclose(
        jnp.einsum("nji,njk->nik", rot, rot), np.eye(3)[None].repeat(50, 0), atol=1e-14
    )
    # Rz(yaw) Ry(pitch) Rx(roll) built from elementary rotations.
    r, p, y = (float(a) for a in rpy[0])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(rot[0], rz @ ry @ rx, atol=1e-14)


def test_fk_inverts_ik_float64(x64):
    robot = stewart_platform()
    poses = random_poses(1, 300, jnp.float64)
    result = jax.jit(stewart_fk)(robot, stewart_ik(robot, poses))
    assert bool(jnp.all(result.converged))
    # Issue 4: FK inverts IK to 1e-10 (mm for positions, rad for angles).
    assert float(jnp.max(jnp.abs(result.pose - poses))) < 1e-10
    assert float(jnp.max(result.residual)) < 1e-11


def test_fk_float32():
    robot = stewart_platform()
    poses = random_poses(2, 100, jnp.float32)
    result = stewart_fk(robot, stewart_ik(robot, poses))
    assert result.pose.dtype == jnp.float32
    assert bool(jnp.all(result.converged))
    # float32 rounding of ~700 mm lengths is ~4e-5 mm; the pose is good to a few 1e-3 mm.
    assert float(jnp.max(jnp.abs(result.pose[:, :3] - poses[:, :3]))) < 1e-2
    assert float(jnp.max(jnp.abs(result.pose[:, 3:] - poses[:, 3:]))) < 1e-4


def test_fk_reports_unreachable_lengths(x64):
    robot = stewart_platform()
    lengths = jnp.asarray([[600.0, 600, 600, 600, 600, 5000.0]])  # no pose has these lengths
    result = stewart_fk(robot, lengths)
    assert not bool(result.converged[0])
    assert not float(result.residual[0]) <= 1e-6


def test_fk_batch_shapes_and_initial_guess(x64):
    robot = stewart_platform()
    poses = random_poses(3, 12, jnp.float64).reshape(3, 4, 6)
    lengths = stewart_ik(robot, poses)
    # A nearby guess (the target itself, perturbed) needs fewer Newton steps.
    result = stewart_fk(robot, lengths, poses + 1e-3, num_iters=4)
    assert result.pose.shape == (3, 4, 6) and result.converged.shape == (3, 4)
    assert bool(jnp.all(result.converged))
    np.testing.assert_allclose(result.pose, poses, atol=1e-10)


def finite_difference_rates(robot, pose, pose_dot, pose_ddot, h):
    """Central differences of IK along the curve pose + s pose_dot + s^2/2 pose_ddot."""

    def lengths(s):
        return np.asarray(stewart_ik(robot, pose + s * pose_dot + 0.5 * s * s * pose_ddot))

    l_m, l_0, l_p = lengths(-h), lengths(0.0), lengths(h)
    return (l_p - l_m) / (2 * h), (l_p - 2 * l_0 + l_m) / (h * h)


def test_limb_rates_match_finite_differences(x64):
    robot = stewart_platform()
    rng = np.random.default_rng(4)
    pose = random_poses(4, 20, jnp.float64)
    pose_dot = jnp.asarray(rng.normal(size=(20, 6)) * [50, 50, 50, 0.1, 0.1, 0.1])
    pose_ddot = jnp.asarray(rng.normal(size=(20, 6)) * [100, 100, 100, 0.2, 0.2, 0.2])
    lengths, vel, acc = stewart_limb_rates(robot, pose, pose_dot, pose_ddot)
    np.testing.assert_allclose(lengths, stewart_ik(robot, pose), rtol=1e-15)
    fd_vel, fd_acc = finite_difference_rates(robot, pose, pose_dot, pose_ddot, 1e-4)
    # Truncation error h^2 |L'''| / 6 ~ 1e-6 mm/s; rounding of the second difference
    # eps L / h^2 ~ 1e-5 mm/s^2.
    np.testing.assert_allclose(vel, fd_vel, atol=1e-6)
    np.testing.assert_allclose(acc, fd_acc, atol=1e-4)
    assert float(jnp.max(jnp.abs(acc))) > 1.0  # the comparison is not between zeros


def test_limb_rates_pure_z_translation_by_hand(x64):
    # Moving straight up keeps the six limbs symmetric: L = sqrt(d^2 + z^2) for the horizontal
    # offset d of every limb, so L' = z z' / L and L'' = (z'^2 + z z'') / L - (z z')^2 / L^3.
    robot = stewart_platform()
    z, zd, zdd = 620.0, 30.0, -80.0
    pose = jnp.asarray([0.0, 0.0, z, 0.0, 0.0, 0.0])
    lengths, vel, acc = stewart_limb_rates(
        robot, pose, jnp.asarray([0.0, 0, zd, 0, 0, 0]), jnp.asarray([0.0, 0, zdd, 0, 0, 0])
    )
    d2 = 500.0**2 + 300.0**2 - 2 * 500.0 * 300.0 * math.cos(math.radians(35.0))
    length = math.sqrt(d2 + z * z)
    np.testing.assert_allclose(lengths, length, rtol=1e-14)
    np.testing.assert_allclose(vel, z * zd / length, rtol=1e-13)
    np.testing.assert_allclose(
        acc, (zd * zd + z * zdd) / length - (z * zd) ** 2 / length**3, rtol=1e-12
    )


def test_helix_target(x64):
    motion = helix_motion()
    t = jnp.linspace(0.0, 10.0, 2001)
    pose = np.asarray(helix_pose(motion, t))
    # 50 mm radius about the z axis, rising 100 mm from 550 mm, 2 turns: back to the start angle.
    np.testing.assert_allclose(jnp.hypot(pose[:, 0], pose[:, 1]), 50.0, rtol=1e-14)
    np.testing.assert_allclose(pose[[0, -1], 2], [550.0, 650.0], atol=1e-12)
    np.testing.assert_allclose(pose[-1, :2], pose[0, :2], atol=1e-10)
    angle = np.unwrap(np.arctan2(pose[:, 1], pose[:, 0]))
    np.testing.assert_allclose(angle[-1] - angle[0], 4 * math.pi, atol=1e-10)
    assert float(np.max(np.abs(pose[:, 3:]))) <= 2 * 0.05 + 1e-12
    # At rest at both ends (quintic time law), moving in between.
    _, pose_dot, pose_ddot = map(np.asarray, helix_derivatives(motion, jnp.asarray([0, 5, 10.0])))
    np.testing.assert_allclose(pose_dot[[0, 2]], 0.0, atol=1e-12)
    np.testing.assert_allclose(pose_ddot[[0, 2]], 0.0, atol=1e-12)
    assert float(np.linalg.norm(pose_dot[1, :3])) > 50.0


def test_helix_limb_motion_consistent_and_matches_finite_differences(x64):
    robot, motion = stewart_platform(), helix_motion()
    t = jnp.linspace(0.3, 9.7, 40)
    lengths, vel, acc, jerk = helix_limb_motion(robot, motion, t)
    ref = stewart_limb_rates(robot, *helix_derivatives(motion, t))
    for ours, theirs in zip((lengths, vel, acc), ref, strict=True):
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-10)
    h = 1e-4
    acc_m = helix_limb_motion(robot, motion, t - h)[2]
    acc_p = helix_limb_motion(robot, motion, t + h)[2]
    len_m, len_p = (stewart_ik(robot, helix_pose(motion, t + s)) for s in (-h, h))
    # Central differences: truncation ~ h^2 times the next derivative (< 1e-3 of the size).
    np.testing.assert_allclose(vel, (len_p - len_m) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(jerk, (acc_p - acc_m) / (2 * h), atol=1e-5)
    assert float(jnp.max(jnp.abs(jerk))) > 10.0


def test_pose_error_small_angles(x64):
    ref = random_poses(5, 10, jnp.float64)
    rng = np.random.default_rng(5)
    axis = rng.normal(size=(10, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = 10.0 ** rng.uniform(-9, -3, size=10)
    # Rotate each reference by a known small angle about a known axis (Rodrigues), read back rpy.
    k = np.zeros((10, 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k = k - k.transpose(0, 2, 1)
    delta = (
        np.eye(3) + np.sin(angle)[:, None, None] * k + (1 - np.cos(angle))[:, None, None] * (k @ k)
    )
    rot = np.asarray(rotation_matrix(ref[:, 3:])) @ delta
    rpy = np.stack(
        [
            np.arctan2(rot[:, 2, 1], rot[:, 2, 2]),
            -np.arcsin(rot[:, 2, 0]),
            np.arctan2(rot[:, 1, 0], rot[:, 0, 0]),
        ],
        axis=1,
    )
    shift = rng.normal(size=(10, 3)) * 1e-3
    pose = jnp.asarray(np.concatenate([np.asarray(ref[:, :3]) + shift, rpy], axis=1))
    position, orientation = pose_error(pose, ref)
    np.testing.assert_allclose(position, np.linalg.norm(shift, axis=1), rtol=1e-9)
    np.testing.assert_allclose(orientation, angle, rtol=1e-5)


def test_jit_vmap_and_no_retrace(x64):
    robot = stewart_platform()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def roundtrip(robot, poses):
        return stewart_fk(robot, stewart_ik(robot, poses)).pose

    poses = random_poses(6, 8, jnp.float64)
    np.testing.assert_allclose(roundtrip(robot, poses), poses, atol=1e-10)
    # New data of the same shape, and a different geometry (arrays, not constants): no retrace.
    other = stewart_platform(base_radius=450.0, platform_radius=250.0)
    moved = poses.at[:, :3].add(5.0)
    np.testing.assert_allclose(roundtrip(other, moved), moved, atol=1e-10)
    # vmap over a batch of motions equals the batched call.
    motion = helix_motion()
    t = jnp.linspace(0.0, 10.0, 5)
    radii = jnp.asarray([20.0, 50.0])
    batched = jax.vmap(lambda r: helix_limb_motion(robot, motion._replace(radius=r), t)[1])(radii)
    for i in range(2):
        np.testing.assert_allclose(
            batched[i],
            helix_limb_motion(robot, motion._replace(radius=radii[i]), t)[1],
            rtol=1e-12,
            atol=1e-12,
        )


def test_inside_scan(x64):
    # FK along a path, warm-started from the previous pose, inside lax.scan.
    robot, motion = stewart_platform(), helix_motion()
    t = jnp.linspace(0.0, 10.0, 21)
    target = helix_pose(motion, t)
    lengths = stewart_ik(robot, target)

    def step(prev, row):
        pose = stewart_fk(robot, row, prev, num_iters=6).pose
        return pose, pose

    _, poses = jax.lax.scan(step, robot.home_pose, lengths)
    np.testing.assert_allclose(poses, target, atol=1e-10)


def test_bad_input():
    robot = stewart_platform()
    with pytest.raises(ValueError, match="pose"):
        stewart_ik(robot, jnp.zeros((4, 5)))
    with pytest.raises(ValueError, match="lengths"):
        stewart_fk(robot, jnp.zeros(7))
    with pytest.raises(ValueError, match="base_radius"):
        stewart_platform(base_radius=-1.0)
    with pytest.raises(ValueError, match="platform_half_angle"):
        stewart_platform(platform_half_angle=75.0)
    with pytest.raises(ValueError, match="duration"):
        helix_motion(duration=0.0)
