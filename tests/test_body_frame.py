"""Tests of the virtual body frame O_G and posture angles."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from segwalk_mjx.metrics.body_frame import body_frame, posture


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_pose(num_segments, heading, pitch, roll, centre, spacing=0.2, z_jitter=None):
    """Segments on a line through ``centre`` along the rotated body x, head first.

    The body rotation is ``Rz(heading) Ry(-pitch) Rx(roll)`` (nose-up pitch positive).

    Returns:
        seg_pos (N, 3), seg_zaxis (N, 3), rotation (3, 3).
    """
    rotation = rot_z(heading) @ rot_y(-pitch) @ rot_x(roll)
    offsets = spacing * ((num_segments - 1) / 2.0 - np.arange(num_segments))  # head at +x
    seg_pos = centre + offsets[:, None] * rotation[:, 0]
    seg_zaxis = np.tile(rotation[:, 2], (num_segments, 1))
    if z_jitter is not None:
        # Twist segments about the body x by angles symmetric about 0: the mean z keeps its
        # direction, only its length shrinks.
        twists = z_jitter * (np.arange(num_segments) - (num_segments - 1) / 2.0)
        seg_zaxis = np.stack([rotation @ rot_x(t) @ np.array([0.0, 0.0, 1.0]) for t in twists])
    return seg_pos, seg_zaxis, rotation


@pytest.mark.parametrize("num_segments", [2, 3, 8])
def test_known_pose_recovered(num_segments):
    heading, pitch, roll = 0.7, 0.25, -0.4
    centre = np.array([1.5, -2.0, 0.31])
    seg_pos, seg_zaxis, rotation = make_pose(num_segments, heading, pitch, roll, centre, z_jitter=0.1)
    origin, x_axis, y_axis, z_axis = body_frame(seg_pos, seg_zaxis)
    np.testing.assert_allclose(origin, centre, atol=1e-12)
    np.testing.assert_allclose(x_axis, rotation[:, 0], atol=1e-9)
    np.testing.assert_allclose(y_axis, rotation[:, 1], atol=1e-9)
    np.testing.assert_allclose(z_axis, rotation[:, 2], atol=1e-9)
    result = posture(seg_pos, seg_zaxis, ground_z=0.05)
    assert result["height"] == pytest.approx(0.31 - 0.05, abs=1e-6)
    assert result["pitch"] == pytest.approx(pitch, abs=1e-6)
    assert result["roll"] == pytest.approx(roll, abs=1e-6)
    assert result["heading"] == pytest.approx(heading, abs=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    heading=st.floats(-3.0, 3.0),
    pitch=st.floats(-1.4, 1.4),
    roll=st.floats(-3.0, 3.0),
    num_segments=st.integers(2, 10),
)
def test_random_poses(heading, pitch, roll, num_segments):
    seg_pos, seg_zaxis, _ = make_pose(num_segments, heading, pitch, roll, np.zeros(3))
    result = posture(seg_pos, seg_zaxis, ground_z=-0.1)
    assert result["height"] == pytest.approx(0.1, abs=1e-6)
    assert result["pitch"] == pytest.approx(pitch, abs=1e-6)
    assert np.angle(np.exp(1j * (result["roll"] - roll))) == pytest.approx(0.0, abs=1e-6)
    if abs(pitch) < 1.3:  # heading is ill-conditioned when the body points nearly vertical
        assert np.angle(np.exp(1j * (result["heading"] - heading))) == pytest.approx(0.0, abs=1e-6)


def test_orientation_tail_to_head_and_signs():
    # Head (segment 0) at +x, body level, left side raised: roll positive; head raised: pitch +.
    seg_pos = np.array([[0.2, 0.0, 0.1], [0.0, 0.0, 0.1], [-0.2, 0.0, 0.1]])
    seg_zaxis = np.tile([0.0, 0.0, 1.0], (3, 1))
    _, x_axis, y_axis, _ = body_frame(seg_pos, seg_zaxis)
    np.testing.assert_allclose(x_axis, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(y_axis, [0.0, 1.0, 0.0], atol=1e-12)  # left
    # Reversed segment order: the head is now at -x, so the forward axis flips.
    _, x_reversed, _, _ = body_frame(seg_pos[::-1], seg_zaxis)
    np.testing.assert_allclose(x_reversed, [-1.0, 0.0, 0.0], atol=1e-12)
    head_up = seg_pos + np.array([[0.0, 0.0, 0.02], [0.0, 0.0, 0.0], [0.0, 0.0, -0.02]])
    assert posture(head_up, seg_zaxis, 0.0)["pitch"] > 0
    lean_right = np.tile(rot_x(0.2) @ [0.0, 0.0, 1.0], (3, 1))  # z tilts toward -y: left side up
    assert posture(seg_pos, lean_right, 0.0)["roll"] == pytest.approx(0.2, abs=1e-12)


def test_vectorised_over_leading_axes():
    rng = np.random.default_rng(11)
    angles = rng.uniform(-0.5, 0.5, size=(4, 5, 3))
    seg_pos = np.empty((4, 5, 3, 3))
    seg_zaxis = np.empty((4, 5, 3, 3))
    for i in range(4):
        for j in range(5):
            seg_pos[i, j], seg_zaxis[i, j], _ = make_pose(3, *angles[i, j], rng.normal(size=3))
    result = posture(seg_pos, seg_zaxis, ground_z=np.zeros((4, 5)))
    assert result["pitch"].shape == (4, 5)
    np.testing.assert_allclose(result["heading"], angles[..., 0], atol=1e-9)
    np.testing.assert_allclose(result["pitch"], angles[..., 1], atol=1e-9)
    np.testing.assert_allclose(result["roll"], angles[..., 2], atol=1e-9)
    np.testing.assert_allclose(posture(seg_pos[1, 2], seg_zaxis[1, 2], 0.0)["roll"], angles[1, 2, 2], atol=1e-9)


def test_bad_shapes():
    with pytest.raises(ValueError):
        body_frame(np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError):
        body_frame(np.zeros((3, 3)), np.zeros((2, 3)))
