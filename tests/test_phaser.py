"""Tests of the Phaser phase estimator on synthetic oscillators with known phase."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.signal import hilbert

from segwalk_mjx.metrics.phaser import DEFAULT_ORDER, Phaser

ACCURACY_RAD = 0.05  # required RMS circular error of the Phaser
NAIVE_RATIO = 0.5  # Phaser error must be below this fraction of the best naive Hilbert error


def wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to (-pi, pi]."""
    return np.angle(np.exp(1j * angle))


def rms_circular_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """RMS of the wrapped difference (rad) after removing its constant circular mean."""
    difference = wrap(estimate - truth)
    offset = np.angle(np.mean(np.exp(1j * difference)))
    return float(np.sqrt(np.mean(wrap(difference - offset) ** 2)))


def naive_hilbert_phase(channel: np.ndarray) -> np.ndarray:
    """Unwrapped angle of the analytic signal of one centred channel (rad)."""
    return np.unwrap(np.angle(hilbert(channel - channel.mean())))


def best_naive_error(trials: list[np.ndarray], truths: list[np.ndarray]) -> float:
    """Mean over trials of the naive single-channel Hilbert error, best channel."""
    per_channel = [
        np.mean([rms_circular_error(naive_hilbert_phase(x[c]), t) for x, t in zip(trials, truths, strict=True)])
        for c in range(trials[0].shape[0])
    ]
    return float(min(per_channel))


# ----------------------------------------------------------------------------------------------
# Radial-isochron limit cycle with non-uniform angular speed.
#   d(theta)/dt = omega (1 + a cos theta),   dr/dt = lam r (1 - r^2)
# Isochrons are radial, so the true phase is a function of the polar angle only:
#   psi(theta) = 2 atan( sqrt((1 - a) / (1 + a)) tan(theta / 2) ),
# advancing uniformly at Omega = omega sqrt(1 - a^2). We simulate psi (uniform drift plus phase
# diffusion) exactly and map it to theta with the inverse, so the truth carries no integration
# error; the radius follows its own noisy relaxation (it does not affect the phase).

SL_SKEW = 0.6  # a: angular speed varies by a factor (1 + a) / (1 - a) = 4 around the cycle
SL_OMEGA = 2.0 * np.pi  # rad/s
SL_DT = 0.01  # s
SL_SAMPLES = 2000  # 20 s, about 16 cycles


def polar_angle_from_phase(psi: np.ndarray, skew: float) -> np.ndarray:
    """Inverse of psi(theta), with the same winding as ``psi`` (rad)."""
    ratio = np.sqrt((1.0 - skew) / (1.0 + skew))
    theta = 2.0 * np.arctan(np.tan(psi / 2.0) / ratio)
    return psi + wrap(theta - psi)  # theta and psi agree at multiples of pi


def stuart_landau_observables(theta: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(4, T) nonlinear observables of the planar state."""
    x, y = radius * np.cos(theta), radius * np.sin(theta)
    return np.stack([x + 0.4 * x**2, np.tanh(1.5 * y), np.exp(0.8 * x) - 0.3 * y, y + 0.3 * x * y])


def stuart_landau_radius(rng: np.random.Generator, samples: int, noise: float) -> np.ndarray:
    """(T,) radius relaxing to 1 from a random start, with Euler-Maruyama noise."""
    radius = np.empty(samples)
    radius[0] = 1.0 + rng.normal(0.0, 0.1)
    kicks = noise * np.sqrt(SL_DT) * rng.normal(size=samples)
    for i in range(samples - 1):
        radius[i + 1] = radius[i] + SL_DT * 2.0 * radius[i] * (1.0 - radius[i] ** 2) + kicks[i]
    return radius


def stuart_landau_trials(
    rng: np.random.Generator,
    num_trials: int,
    measurement_noise: float = 0.03,
    phase_noise: float = 0.05,
    radius_noise: float = 0.05,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Trials (4, T) with random initial phases and their true phases (T,) in rad."""
    frequency = SL_OMEGA * np.sqrt(1.0 - SL_SKEW**2)
    time = SL_DT * np.arange(SL_SAMPLES)
    trials, truths = [], []
    for _ in range(num_trials):
        diffusion = phase_noise * np.sqrt(SL_DT) * np.cumsum(rng.normal(size=SL_SAMPLES))
        psi = rng.uniform(0.0, 2.0 * np.pi) + frequency * time + diffusion
        theta = polar_angle_from_phase(psi, SL_SKEW)
        radius = stuart_landau_radius(rng, SL_SAMPLES, radius_noise)
        observed = stuart_landau_observables(theta, radius)
        trials.append(observed + measurement_noise * rng.normal(size=observed.shape))
        truths.append(psi)
    return trials, truths


# ----------------------------------------------------------------------------------------------
# Van der Pol oscillator on its limit cycle.

VDP_MU = 1.5
VDP_DT = 0.05  # s
VDP_SAMPLES = 2000  # 100 s, about 14 cycles of the 7.1 s period (measured in the fixture)


def van_der_pol(_, state, mu=VDP_MU):
    """Right-hand side of x'' - mu (1 - x^2) x' + x = 0 as a first-order system."""
    x, v = state
    return [v, mu * (1.0 - x * x) * v - x]


@pytest.fixture(scope="module")
def van_der_pol_cycle():
    """Dense solution on the limit cycle, its period (s) and a reference upward crossing time."""
    settle = solve_ivp(van_der_pol, (0.0, 100.0), [2.0, 0.0], rtol=1e-10, atol=1e-10, dense_output=True)
    grid = np.linspace(60.0, 100.0, 400001)
    x = settle.sol(grid)[0]
    k = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    crossings = grid[k] - x[k] * (grid[k + 1] - grid[k]) / (x[k + 1] - x[k])
    period = float(np.mean(np.diff(crossings)))
    start = float(crossings[0])
    span = period + VDP_DT * VDP_SAMPLES + 1.0
    cycle = solve_ivp(van_der_pol, (start, start + span), settle.sol(start), rtol=1e-10, atol=1e-10, dense_output=True)
    return cycle, period, start


def van_der_pol_trials(rng, cycle, period, start, num_trials, noise=0.03):
    """Trials (4, T) starting at random points of the cycle; truth 2 pi (t - t0) / period."""
    trials, truths = [], []
    for _ in range(num_trials):
        time = start + rng.uniform(0.0, period) + VDP_DT * np.arange(VDP_SAMPLES)
        x, v = cycle.sol(time)
        observed = np.stack([x, v, np.tanh(x) + 0.3 * v, np.exp(0.3 * x) - 0.1 * v])
        trials.append(observed + noise * rng.normal(size=observed.shape))
        truths.append(2.0 * np.pi * (time - start) / period)
    return trials, truths


# ----------------------------------------------------------------------------------------------


def test_stuart_landau_nonuniform_phase_speed():
    rng = np.random.default_rng(20080501)
    trials, truths = stuart_landau_trials(rng, 10)
    phaser = Phaser.fit(trials[:6])
    held_out, held_truth = trials[6:], truths[6:]
    errors = [rms_circular_error(phaser.phase(x), t) for x, t in zip(held_out, held_truth, strict=True)]
    naive = best_naive_error(held_out, held_truth)
    print(f"Stuart-Landau: Phaser RMS {np.round(errors, 4)} rad, best naive Hilbert {naive:.4f} rad")
    assert max(errors) < ACCURACY_RAD
    assert np.mean(errors) < NAIVE_RATIO * naive


def test_van_der_pol_limit_cycle(van_der_pol_cycle):
    cycle, period, start = van_der_pol_cycle
    rng = np.random.default_rng(1920)
    trials, truths = van_der_pol_trials(rng, cycle, period, start, 10)
    phaser = Phaser.fit(trials[:6])
    held_out, held_truth = trials[6:], truths[6:]
    errors = [rms_circular_error(phaser.phase(x), t) for x, t in zip(held_out, held_truth, strict=True)]
    naive = best_naive_error(held_out, held_truth)
    print(f"van der Pol (T={period:.3f} s): Phaser RMS {np.round(errors, 4)} rad, best naive {naive:.4f} rad")
    assert max(errors) < ACCURACY_RAD
    assert np.mean(errors) < NAIVE_RATIO * naive


def coupled_pair(rng, lag: float, coupling: float = 1.5, phase_noise: float = 0.05):
    """Two identical skewed oscillators, phase-coupled so that psi2 - psi1 locks to ``lag``.

    d psi1 = Omega + K sin(psi2 - psi1 - lag),  d psi2 = Omega + K sin(psi1 - psi2 + lag);
    the difference obeys d chi = -2 K sin(chi - lag): stable at chi = lag.

    Returns:
        observations: two (4, T) arrays; truths: two (T,) true phases (rad).
    """
    frequency = SL_OMEGA * np.sqrt(1.0 - SL_SKEW**2)
    psi = np.empty((2, SL_SAMPLES))
    psi[:, 0] = rng.uniform(0.0, 2.0 * np.pi, size=2)
    kicks = phase_noise * np.sqrt(SL_DT) * rng.normal(size=(2, SL_SAMPLES))
    for i in range(SL_SAMPLES - 1):
        chi = psi[1, i] - psi[0, i]
        psi[0, i + 1] = psi[0, i] + SL_DT * (frequency + coupling * np.sin(chi - lag)) + kicks[0, i]
        psi[1, i + 1] = psi[1, i] + SL_DT * (frequency - coupling * np.sin(chi - lag)) + kicks[1, i]
    observations = []
    for k in range(2):
        theta = polar_angle_from_phase(psi[k], SL_SKEW)
        observed = stuart_landau_observables(theta, stuart_landau_radius(rng, SL_SAMPLES, 0.05))
        observations.append(observed + 0.03 * rng.normal(size=observed.shape))
    return observations, list(psi)


def test_coupled_oscillators_recover_lag():
    rng = np.random.default_rng(7)
    lag = 1.0  # rad
    training = []
    for _ in range(3):
        observations, _ = coupled_pair(rng, lag)
        training.extend(observations)
    phaser = Phaser.fit(training)
    observations, truths = coupled_pair(rng, lag)
    phases = phaser.phase_batch(np.stack(observations))
    locked = slice(SL_SAMPLES // 2, None)  # the pair locks within about 1 s; use the 2nd half
    recovered = np.angle(np.mean(np.exp(1j * (phases[1, locked] - phases[0, locked]))))
    true_lag = np.angle(np.mean(np.exp(1j * (truths[1][locked] - truths[0][locked]))))
    print(f"coupled pair: recovered lag {recovered:.4f} rad, true {true_lag:.4f} (set {lag})")
    assert abs(wrap(recovered - lag)) < 0.05
    assert abs(wrap(recovered - true_lag)) < 0.05


def test_phase_batch_matches_rows():
    rng = np.random.default_rng(3)
    trials, _ = stuart_landau_trials(rng, 5)
    phaser = Phaser.fit(trials[:3])
    batch = np.stack(trials)
    for backend in ("numpy", "jax"):
        batched = phaser.phase_batch(batch, backend=backend)
        rows = np.stack([phaser.phase(x, backend=backend) for x in trials])
        assert batched.shape == (5, SL_SAMPLES)
        np.testing.assert_allclose(batched, rows, atol=1e-4)
    # Both backends agree (jax runs in float32 by default).
    np.testing.assert_allclose(
        phaser.phase_batch(batch, backend="jax"), phaser.phase_batch(batch, backend="numpy"), atol=1e-3
    )


def test_phase_batch_chunking_and_nan_rows_are_independent():
    rng = np.random.default_rng(4)
    trials, _ = stuart_landau_trials(rng, 5)
    phaser = Phaser.fit(trials[:3])
    batch = np.stack(trials)
    reference = phaser.phase_batch(batch, backend="numpy")
    np.testing.assert_allclose(phaser.phase_batch(batch, chunk_rows=2, backend="numpy"), reference)
    batch[2, :, 100:] = np.nan  # a diverged trial
    with_nan = phaser.phase_batch(batch, backend="numpy")
    np.testing.assert_allclose(np.delete(with_nan, 2, axis=0), np.delete(reference, 2, axis=0))


def test_phase_advances_and_zero_at_section():
    rng = np.random.default_rng(5)
    trials, _ = stuart_landau_trials(rng, 6, measurement_noise=0.0, phase_noise=0.0, radius_noise=0.0)
    phaser = Phaser.fit(trials[:4])
    phase = phaser.phase(trials[4])
    assert np.all(np.diff(phase[50:-50]) > 0)
    # Phase 0 sits at the section: the section signal crosses zero upward where phase ~ 0 mod 2pi.
    z = (trials[4] - phaser.mean[:, None]) / phaser.scale[:, None]
    section = phaser.section_weights @ (z - z.mean(axis=1, keepdims=True))
    up = np.nonzero((section[:-1] < 0) & (section[1:] >= 0))[0][2:-2]
    assert np.abs(np.angle(np.mean(np.exp(1j * phase[up])))) < 0.2


def test_round_trip_and_defaults():
    rng = np.random.default_rng(6)
    trials, _ = stuart_landau_trials(rng, 3)
    phaser = Phaser.fit(trials)
    assert phaser.order == DEFAULT_ORDER
    phaser.phase(trials[0], backend="jax")  # compiles and caches the jax evaluator
    pickled = pickle.loads(pickle.dumps(phaser))
    np.testing.assert_allclose(pickled.phase(trials[1], backend="numpy"), phaser.phase(trials[1], backend="numpy"))
    clone = Phaser.from_dict(phaser.to_dict())
    np.testing.assert_allclose(clone.phase(trials[0], backend="numpy"), phaser.phase(trials[0], backend="numpy"))


def test_second_harmonic_channel_is_switched_off():
    rng = np.random.default_rng(8)
    trials, truths = stuart_landau_trials(rng, 6)
    # Append a channel oscillating at twice the frequency: its protophase winds twice a cycle.
    doubled = [np.vstack([x, np.cos(2.0 * t)]) for x, t in zip(trials, truths, strict=True)]
    with pytest.warns(RuntimeWarning, match="switched off"):
        phaser = Phaser.fit(doubled[:4])
    assert not phaser.active[-1]
    assert rms_circular_error(phaser.phase(doubled[4]), truths[4]) < ACCURACY_RAD


def test_invalid_input():
    with pytest.raises(ValueError):
        Phaser.fit([])
    with pytest.raises(ValueError):
        Phaser.fit([np.ones((3, 100))])
    with pytest.raises(ValueError):
        Phaser.fit([np.zeros((2, 100)), np.zeros((3, 100))])
