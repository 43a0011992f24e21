"""Locomotion and posture statistics of trials: speed, heading drift, foot slip, falls, divergence.

Inputs follow the observation dict of :mod:`.gait` (a leading batch axis is allowed everywhere).
"""

from __future__ import annotations

import numpy as np

from segwalk_mjx.metrics.defaults import DEFAULT_FALL_DURATION_S, DEFAULT_FALL_HEIGHT_FRACTION, DEFAULT_FALL_TILT_RAD


def forward_speed(origin: np.ndarray, x_axis: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Net forward speed of the body centroid.

    Net horizontal displacement of the body origin, projected on the mean horizontal forward
    direction over the record, divided by the duration. Negative when walking backwards.

    Args:
        origin: (..., T, 3) body frame origin (m).
        x_axis: (..., T, 3) body forward axis (unit).
        time: (T,) s.

    Returns:
        (...) speed (m/s).
    """
    origin = np.asarray(origin, dtype=np.float64)
    heading = np.asarray(x_axis, dtype=np.float64)[..., :2]
    heading = heading / np.maximum(np.linalg.norm(heading, axis=-1, keepdims=True), 1e-12)
    mean_heading = heading.mean(axis=-2)
    mean_heading = mean_heading / np.maximum(np.linalg.norm(mean_heading, axis=-1, keepdims=True), 1e-12)
    displacement = origin[..., -1, :2] - origin[..., 0, :2]
    return np.einsum("...i,...i->...", displacement, mean_heading) / (time[-1] - time[0])


def heading_drift(heading: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Change of heading over the record.

    Least-squares slope of the unwrapped heading times the duration: the body frame's heading
    wobbles within each stride, so end-minus-start would mostly measure the stride phase.

    Args:
        heading: (..., T) body heading (rad).
        time: (T,) s.

    Returns:
        (...) heading change (rad), counter-clockwise positive.
    """
    unwrapped = np.unwrap(np.asarray(heading, dtype=np.float64), axis=-1)
    centred_time = time - time.mean()
    # Row by row (not a matrix product, whose BLAS blocking depends on the batch): a trial's
    # number must not depend on which trials share its batch.
    slope = np.sum((unwrapped - unwrapped.mean(axis=-1, keepdims=True)) * centred_time, axis=-1) / np.sum(
        centred_time * centred_time
    )
    return slope * (time[-1] - time[0])


def foot_slip(foot_pos: np.ndarray, contact: np.ndarray, time: np.ndarray) -> np.ndarray:
    """Mean horizontal speed of feet while in contact.

    Uses every sample interval during which a foot is in contact at both ends.

    Args:
        foot_pos: (..., T, N, 2, 3) foot tip positions (m).
        contact: (..., T, N, 2) bool foot contact.
        time: (T,) s.

    Returns:
        (...) mean slip speed (m/s); NaN when no foot is ever in contact over an interval.
    """
    foot_pos = np.asarray(foot_pos, dtype=np.float64)
    contact = np.asarray(contact, dtype=bool)
    dt = np.diff(time)[:, None, None]  # (T-1, 1, 1)
    speed = np.linalg.norm(np.diff(foot_pos[..., :2], axis=-4), axis=-1) / dt  # (..., T-1, N, 2)
    both = contact[..., 1:, :, :] & contact[..., :-1, :, :]
    count = both.sum(axis=(-3, -2, -1))
    total = np.where(both, speed, 0.0).sum(axis=(-3, -2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan)


def fell(
    height: np.ndarray,
    pitch: np.ndarray,
    roll: np.ndarray,
    time: np.ndarray,
    nominal_height: float,
    height_fraction: float = DEFAULT_FALL_HEIGHT_FRACTION,
    min_duration_s: float = DEFAULT_FALL_DURATION_S,
    max_tilt_rad: float = DEFAULT_FALL_TILT_RAD,
) -> np.ndarray:
    """Whether the body fell.

    A trial fell if its body height stayed below ``height_fraction * nominal_height`` for at
    least ``min_duration_s`` without interruption, or if ``|pitch|`` or ``|roll|`` of the body
    frame exceeded ``max_tilt_rad`` at any sample. NaN heights (no ground) never count as low.

    Args:
        height: (..., T) body height above ground (m).
        pitch: (..., T) body pitch (rad).
        roll: (..., T) body roll (rad).
        time: (T,) s.
        nominal_height: standing height of the body origin (m).
        height_fraction: low-height threshold as a fraction of ``nominal_height``.
        min_duration_s: how long the body must stay low (s).
        max_tilt_rad: tilt limit (rad).

    Returns:
        (...) bool.
    """
    height = np.asarray(height, dtype=np.float64)
    low = height < height_fraction * nominal_height
    index = np.arange(low.shape[-1])
    last_high = np.maximum.accumulate(np.where(low, -1, index), axis=-1)
    run_start = np.clip(last_high + 1, 0, low.shape[-1] - 1)
    low_for = np.where(low, time - time[run_start], -np.inf)
    too_low = np.any(low_for >= min_duration_s, axis=-1)
    tilted = np.any((np.abs(pitch) > max_tilt_rad) | (np.abs(roll) > max_tilt_rad), axis=-1)
    return too_low | tilted


def diverged(obs: dict) -> np.ndarray:
    """Whether each trial diverged.

    Reads ``obs['diverged']`` either per sample, (..., T) bool set from the step of divergence
    on, or per trial, (...) bool (the simulator's final flag); a per-sample
    ``obs['diverged_series']`` takes precedence when present.

    Args:
        obs: observation dict with ``seg_pos`` (..., T, N, 3) and ``diverged``.

    Returns:
        (...) bool.
    """
    leading = np.ndim(obs["seg_pos"]) - 3
    flags = np.asarray(obs.get("diverged_series", obs["diverged"]), dtype=bool)
    if flags.ndim == leading + 1:
        return np.any(flags, axis=-1)
    if flags.ndim == leading:
        return flags
    raise ValueError(f"diverged has shape {flags.shape}; expected leading axes {leading} (+ time)")
