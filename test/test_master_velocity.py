"""Velocity estimator: noise attenuation, tracking lag, and never passing stale or NaN samples."""

from __future__ import annotations

import itertools
import math
import random
import statistics

import pytest

from exo_ros.master.velocity import VelocityEstimator, VelocityFilterConfig

DT = 0.002  # 500 Hz
CONFIG = VelocityFilterConfig(cutoff_hz=20.0, timeout_s=0.05)
TAU = CONFIG.time_constant_s


def _run(positions, dt=DT, config=CONFIG, t0=100.0):
    est = VelocityEstimator(config)
    out = []
    for k, x in enumerate(positions):
        est.update(x, t0 + k * dt)
        out.append(est.estimate(t0 + k * dt))
    return out


def test_noise_is_attenuated_well_below_the_naive_difference() -> None:
    rng = random.Random(7)
    sigma, v = 1e-3, 0.5
    xs = [v * k * DT + rng.gauss(0.0, sigma) for k in range(20000)]
    naive = [(b - a) / DT for a, b in itertools.pairwise(xs)]
    est = [e.velocity for e in _run(xs)][500:]
    naive_std = statistics.pstdev(naive)
    est_std = statistics.pstdev(est)
    alpha = DT / (TAU + DT)
    assert est_std < 0.25 * naive_std
    assert est_std / naive_std == pytest.approx(alpha / math.sqrt(2 - alpha), rel=0.15)
    assert statistics.fmean(est) == pytest.approx(v, abs=0.02)  # unbiased


def test_encoder_quantisation_does_not_become_velocity_spikes() -> None:
    lsb = 25.0 / 65535  # AK 16-bit position field over ±12.5 rad
    xs = [round(0.05 * k * DT / lsb) * lsb for k in range(5000)]
    est = [e.velocity for e in _run(xs)][1000:]
    assert max(abs(v - 0.05) for v in est) < 0.3 * lsb / DT


def test_tracks_a_position_ramp_with_bounded_lag() -> None:
    """A velocity step (position ramp) is followed like a first-order lag of τ."""
    v = 1.2
    xs = [0.0] * 50 + [v * k * DT for k in range(1, 400)]
    est = [e.velocity for e in _run(xs)]
    start = 50
    reach = next(i for i in range(start, len(est)) if est[i] >= 0.9 * v) - start
    assert reach * DT <= 2.6 * TAU  # 2.3 τ for an ideal first-order lag
    settled = est[start + int(6 * TAU / DT):]
    assert max(abs(e - v) for e in settled) < 0.01 * v


def test_constant_acceleration_lags_by_tau() -> None:
    a = 3.0
    xs = [0.5 * a * (k * DT) ** 2 for k in range(2000)]
    out = _run(xs)
    k = 1500
    true_v = a * k * DT
    lag = true_v - out[k].velocity
    # The backward difference itself lags by dt/2; the filter adds τ.
    assert lag == pytest.approx(a * (TAU + DT / 2), rel=0.1)


def test_irregular_sample_times_still_track() -> None:
    rng = random.Random(3)
    est = VelocityEstimator(CONFIG)
    t = 10.0
    for _ in range(2000):
        t += rng.uniform(0.001, 0.004)
        est.update(-0.7 * t, t)
    e = est.estimate(t)
    assert e.valid and e.velocity == pytest.approx(-0.7, abs=1e-9)


def test_needs_two_samples_and_goes_stale_after_the_timeout() -> None:
    est = VelocityEstimator(CONFIG)
    assert not est.estimate(0.0).valid
    assert est.update(1.0, 0.0)
    assert not est.estimate(0.0).valid  # position known, velocity not yet
    assert est.update(1.002, 0.002)
    e = est.estimate(0.002)
    assert e.valid and e.velocity == pytest.approx(1.0) and e.position == 1.002
    assert est.estimate(0.002 + 0.05).valid
    stale = est.estimate(0.002 + 0.0501)
    assert not stale.valid
    assert stale.stamp == 0.002  # the estimate says how old it is


def test_nan_sample_is_invalid_until_fresh_samples_arrive() -> None:
    est = VelocityEstimator(CONFIG)
    for k in range(10):
        est.update(0.1 * k * DT, k * DT)
    assert est.estimate(9 * DT).valid
    assert not est.update(math.nan, 10 * DT)
    assert not est.estimate(10 * DT).valid
    assert not est.update(math.inf, 11 * DT)
    assert not est.update(0.0, math.nan)
    assert est.nonfinite == 3
    est.update(0.1 * 12 * DT, 12 * DT)
    assert not est.estimate(12 * DT).valid  # restarted: one sample, no velocity yet
    est.update(0.1 * 13 * DT, 13 * DT)
    e = est.estimate(13 * DT)
    assert e.valid and e.velocity == pytest.approx(0.1)


def test_gap_restarts_instead_of_differencing_across_it() -> None:
    est = VelocityEstimator(CONFIG)
    est.update(0.0, 0.0)
    est.update(0.0, 0.002)
    est.update(5.0, 1.0)  # a second later, far away: not a 5 rad/s motion
    assert not est.estimate(1.0).valid
    assert est.restarts == 1
    est.update(5.001, 1.002)
    e = est.estimate(1.002)
    assert e.valid and e.velocity == pytest.approx(0.5)


def test_repeated_or_old_stamps_are_refused() -> None:
    est = VelocityEstimator(CONFIG)
    est.update(0.0, 1.0)
    est.update(0.002, 1.002)
    assert not est.update(9.0, 1.002)
    assert not est.update(9.0, 0.5)
    assert est.out_of_order == 2
    e = est.estimate(1.002)
    assert e.position == 0.002 and e.valid


def test_future_stamp_beyond_timeout_is_not_fresh() -> None:
    est = VelocityEstimator(CONFIG)
    est.update(0.0, 10.0)
    est.update(0.0, 10.002)
    assert not est.estimate(9.0).valid  # the sample clock is ahead: do not trust it


@pytest.mark.parametrize("kwargs", [{"cutoff_hz": 0.0}, {"timeout_s": -1.0},
                                    {"cutoff_hz": math.nan}, {"timeout_s": True}])
def test_config_validation(kwargs) -> None:
    with pytest.raises(ValueError, match="positive finite"):
        VelocityFilterConfig(**kwargs)


def test_reset_forgets() -> None:
    est = VelocityEstimator(CONFIG)
    est.update(0.0, 0.0)
    est.update(0.1, 0.002)
    est.reset()
    assert not est.estimate(0.002).valid
