"""robots.urmath: pose math against closed forms."""

from __future__ import annotations

import math

import numpy as np

from adaptforce.robots.urmath import frame_with_z_along, matrix_to_rotvec, rotation_angle_between, rotvec_to_matrix


def test_rotation_by_pi_about_y_points_the_tool_down():
    R = rotvec_to_matrix([0.0, math.pi, 0.0])
    # R_y(π) = diag(-1, 1, -1) exactly; 1e-12 covers sin(π) ≈ 1.2e-16 rounding.
    np.testing.assert_allclose(R, np.diag([-1.0, 1.0, -1.0]), atol=1e-12)


def test_rotvec_round_trip_including_near_pi():
    rng = np.random.default_rng(0)
    for angle in (0.0, 1e-7, 0.3, 2.0, math.pi - 1e-8, math.pi):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        rv = axis * angle
        back = matrix_to_rotvec(rotvec_to_matrix(rv))
        # Same rotation (rv and -rv are the same rotation at exactly π): compare matrices.
        np.testing.assert_allclose(rotvec_to_matrix(back), rotvec_to_matrix(rv), atol=1e-9)
        assert rotation_angle_between(rv, back) < 1e-6


def test_task_frame_z_is_the_probe_axis():
    for axis in ([0, 0, -1], [0, 0, 1], [1, 0, 0], [0.3, -0.4, -0.866]):
        frame = frame_with_z_along(axis, (0.1, 0.2, 0.3))
        z = rotvec_to_matrix(frame[3:])[:, 2]
        np.testing.assert_allclose(z, np.asarray(axis) / np.linalg.norm(axis), atol=1e-9)
        assert frame[:3] == [0.1, 0.2, 0.3]
