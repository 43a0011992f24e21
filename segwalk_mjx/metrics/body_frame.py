"""The paper's virtual body frame O_G and the body posture derived from it.

The robot has no torso, so the paper defines a virtual frame ("Phase Estimation and Coordinate
Definition"):

* origin: centroid of the N segment positions;
* forward axis x: first principal component of the segment positions (eigenvector of the
  largest eigenvalue of their covariance), oriented from tail to head (segment 0 is the head,
  segment N-1 the tail);
* up axis z: the mean of the segments' z-axes, Gram-Schmidt orthogonalised against x;
* lateral axis y = z x x (points to the robot's left when z is up and x forward).

All functions are numpy and vectorised over any leading axes ``...`` (time, batch).
"""

from __future__ import annotations

import numpy as np

_TINY = 1e-12


def _normalize(vectors: np.ndarray) -> np.ndarray:
    """Unit vectors along the last axis (zero vectors stay zero)."""
    norm = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return vectors / np.where(norm > _TINY, norm, 1.0)


def body_frame(seg_pos: np.ndarray, seg_zaxis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Virtual body frame O_G of a segmented body.

    Args:
        seg_pos: (..., N, 3) world positions of the segment frames (m); segment 0 is the head.
            N >= 2.
        seg_zaxis: (..., N, 3) world direction of each segment frame's z-axis (unit vectors).

    Returns:
        origin: (..., 3) centroid of the segment positions (m).
        x_axis: (..., 3) unit forward axis, ``x_axis . (seg_pos[0] - seg_pos[N-1]) >= 0``.
        y_axis: (..., 3) unit lateral axis ``z_axis x x_axis`` (left).
        z_axis: (..., 3) unit up axis, orthogonal to ``x_axis``.

        Poses with non-finite positions give NaN axes.

    Raises:
        ValueError: if the shapes disagree or N < 2.
    """
    seg_pos = np.asarray(seg_pos, dtype=np.float64)
    seg_zaxis = np.asarray(seg_zaxis, dtype=np.float64)
    if seg_pos.shape != seg_zaxis.shape or seg_pos.shape[-1] != 3 or seg_pos.ndim < 2:
        raise ValueError("seg_pos and seg_zaxis must both have shape (..., N, 3)")
    if seg_pos.shape[-2] < 2:
        raise ValueError("the body frame needs at least 2 segments")
    origin = seg_pos.mean(axis=-2)
    centred = seg_pos - origin[..., None, :]
    covariance = np.einsum("...ni,...nj->...ij", centred, centred)
    # Non-finite poses (a diverged simulation) give NaN axes instead of a LinAlgError.
    finite = np.all(np.isfinite(covariance), axis=(-2, -1))
    covariance = np.where(finite[..., None, None], covariance, np.eye(3))
    _, vectors = np.linalg.eigh(covariance)  # eigenvalues ascending
    x_axis = np.where(finite[..., None], vectors[..., :, -1], np.nan)
    # Orient tail -> head: the PCA eigenvector's sign is arbitrary.
    head_minus_tail = seg_pos[..., 0, :] - seg_pos[..., -1, :]
    sign = np.where(np.einsum("...i,...i->...", x_axis, head_minus_tail) < 0, -1.0, 1.0)
    x_axis = x_axis * sign[..., None]
    mean_z = seg_zaxis.mean(axis=-2)
    z_axis = _normalize(mean_z - np.einsum("...i,...i->...", mean_z, x_axis)[..., None] * x_axis)
    y_axis = np.cross(z_axis, x_axis)
    return origin, x_axis, y_axis, z_axis


def posture(seg_pos: np.ndarray, seg_zaxis: np.ndarray, ground_z: np.ndarray) -> dict[str, np.ndarray]:
    """Height, pitch, roll and heading of the virtual body frame.

    The angles are the Z-Y-X (heading, pitch, roll) Euler angles of the frame, with pitch
    signed nose-up positive: for a frame ``R = Rz(heading) Ry(-pitch) Rx(roll)`` applied to the
    world axes, the values below are recovered exactly (|pitch| < pi/2).

    Args:
        seg_pos: (..., N, 3) world positions of the segment frames (m); segment 0 is the head.
        seg_zaxis: (..., N, 3) world z-axes of the segment frames (unit vectors).
        ground_z: (...) mean terrain height under the segments (m), so that the height is the
            segments' mean clearance (the centroid's own ground reads a long body low over a
            crest); NaN gives NaN height (e.g. no ground, floating runs).

    Returns:
        dict of (...) arrays:
            ``height``: origin z minus ``ground_z`` (m).
            ``pitch``: ``asin(x_axis_z)`` (rad), positive when the head is above the tail.
            ``roll``: ``atan2(y_axis_z, z_axis_z)`` (rad), right-hand rotation about the forward
                axis: positive when the left side (+y) is up, i.e. the body leans to its right.
            ``heading``: ``atan2(x_axis_y, x_axis_x)`` (rad), counter-clockwise from world +x
                seen from above.
    """
    return posture_from_frame(body_frame(seg_pos, seg_zaxis), ground_z)


def posture_from_frame(frame: tuple, ground_z: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`posture` of an already computed ``body_frame`` (origin, x, y, z axes)."""
    origin, x_axis, y_axis, z_axis = frame
    return {
        "height": origin[..., 2] - np.asarray(ground_z, dtype=np.float64),
        "pitch": np.arcsin(np.clip(x_axis[..., 2], -1.0, 1.0)),
        "roll": np.arctan2(y_axis[..., 2], z_axis[..., 2]),
        "heading": np.arctan2(x_axis[..., 1], x_axis[..., 0]),
    }
