"""The report's frequency response, from a synthetic bag whose slave is a known linear system.

The master sweeps (the shipped `chirp` profile, 0.1 → 2 Hz); the slave's position is that
sweep through a second-order system ω_n²/(s² + 2ζω_n s + ω_n²) (ω_n = 2π·1 Hz, ζ = 0.3) or a
first-order lag 1/(1 + τs), integrated by RK4 at the sample period (the input linear between
samples). Their gain, phase, −3 dB bandwidth and peak are computed analytically here:
bandwidth ω_n √(1 − 2ζ² + √((1 − 2ζ²)² + 1)) and peak 1/(2ζ√(1 − ζ²)) at ω_n √(1 − 2ζ²) for
the second order, 1/(2πτ) and −45° for the first.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_ros.control.diagnostics import CONTROL_STATUS, ControlKey, Level
from exo_ros.master.trajectory import Chirp
from exo_ros.recording.frequency import frequency_response, tukey
from exo_ros.recording.metrics import compute_metrics
from exo_ros.recording.plots import tracking_band
from exo_ros.recording.report import _frequency_markdown, make_report
from exo_ros.recording.session import load_session
from exo_ros.recording.synthetic import (
    diagnostic_array,
    exercise_session,
    joint_state,
    write_bag,
)

RATE = 100.0
WN, ZETA = 2.0 * math.pi * 1.0, 0.3
TAU = 0.1  # s: first-order lag, corner 1.59 Hz
START_NS = 1_700_000_000_000_000_000
SWEEP = Chirp(math.radians(4.0), 0.8, 0.1, 2.0, sweep_s=40.0, ramp_s=3.0)


def second_order(s: complex) -> complex:
    return WN * WN / (s * s + 2.0 * ZETA * WN * s + WN * WN)


def first_order(s: complex) -> complex:
    return 1.0 / (1.0 + TAU * s)


def _rk4(deriv, state, u0, u1, h):
    um = 0.5 * (u0 + u1)
    k1 = deriv(state, u0)
    k2 = deriv(state + 0.5 * h * k1, um)
    k3 = deriv(state + 0.5 * h * k2, um)
    k4 = deriv(state + h * k3, u1)
    return state + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def respond(u: np.ndarray, order: int, period: float) -> np.ndarray:
    """The system's output to the samples `u`, starting at rest at u[0]."""
    if order == 2:
        def deriv(x, uu):
            return np.array([x[1], WN * WN * (uu - x[0]) - 2.0 * ZETA * WN * x[1]])
        state = np.array([u[0], 0.0])
    else:
        def deriv(x, uu):
            return np.array([(uu - x[0]) / TAU])
        state = np.array([u[0]])
    out = np.empty(len(u))
    for i in range(len(u)):
        out[i] = state[0]
        if i + 1 < len(u):
            state = _rk4(deriv, state, u[i], u[i + 1], period)
    return out


def sweep_entries(order: int, *, seconds: float = 46.0, following_from: float = 0.0):
    """Master = SWEEP on the knee (the ankle holds), slave = the system's response; controller
    statuses every 0.5 s, following from `following_from` s on (before: engaging)."""
    n = int(seconds * RATE)
    t = np.arange(n) / RATE
    knee = np.array([SWEEP.sample(x).position for x in t])
    slave = respond(knee, order, 1.0 / RATE)
    entries = []
    for i in range(n):
        ns = START_NS + round(t[i] * 1e9)
        entries.append(("/master/joint_states", ns,
                        joint_state(ns, ["knee", "ankle"], [knee[i], 0.0], [0.0, 0.0])))
        entries.append(("/slave/joint_states", ns + 300_000,
                        joint_state(ns, ["knee", "ankle"], [slave[i], 0.0], [0.0, 0.0])))
    for tick in range(1, int(seconds / 0.5)):
        engaged = tick * 0.5 >= following_from
        values = {ControlKey.MODE: "follow", ControlKey.RAMP: "1.00",
                  ControlKey.ENGAGE: "1.00" if engaged else "0.50"}
        stamp = START_NS + round(tick * 0.5e9)
        entries.append(("/diagnostics", stamp, diagnostic_array(stamp, [
            (CONTROL_STATUS, int(Level.OK), "mode follow", values)])))
    return entries


@pytest.fixture(scope="module")
def second_order_bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("fr") / "second", sweep_entries(2))


def test_a_second_order_slave_gives_its_analytic_gain_phase_peak_and_bandwidth(
        second_order_bag):
    m = compute_metrics(load_session(second_order_bag))
    assert set(m.frequency_response) == {"knee"}  # the ankle held: no band
    r = m.frequency_response["knee"]
    f = np.array(r.frequency_hz)
    assert f[0] < 0.12 and f[-1] > 1.8  # the sweep's band, from the master's spectrum alone
    h = np.array([second_order(2j * math.pi * x) for x in f])
    sweep = f >= 0.1  # below it only the window's edges carry the master's energy
    assert np.max(np.abs(np.array(r.gain_db) - 20 * np.log10(np.abs(h)))[sweep]) < 0.25
    assert np.max(np.abs(np.array(r.phase_deg) - np.degrees(np.unwrap(np.angle(h))))[sweep]) < 2.0
    assert r.phase_deg[-1] < -150.0  # past the resonance the slave lags by nearly half a cycle
    c = 1.0 - 2.0 * ZETA**2
    bandwidth = WN * math.sqrt(c + math.sqrt(c * c + 1.0)) / (2.0 * math.pi)
    assert r.bandwidth_hz == pytest.approx(bandwidth, rel=0.01)
    assert r.peak_db == pytest.approx(20 * math.log10(1.0 / (2 * ZETA * math.sqrt(1 - ZETA**2))),
                                      abs=0.1)
    assert r.peak_hz == pytest.approx(WN * math.sqrt(c) / (2 * math.pi), rel=0.05)


def test_a_first_order_lag_gives_its_corner_and_minus_45_degrees_there():
    t = np.arange(int(46.0 * RATE)) / RATE
    knee = np.array([SWEEP.sample(x).position for x in t])
    r = frequency_response("knee", t, knee, respond(knee, 1, 1.0 / RATE))
    corner = 1.0 / (2.0 * math.pi * TAU)
    assert r.bandwidth_hz == pytest.approx(corner, rel=0.01)
    phase = np.interp(math.log(corner), np.log(r.frequency_hz), r.phase_deg)
    assert phase == pytest.approx(-45.0, abs=1.0)
    f = np.array(r.frequency_hz)
    h = np.array([first_order(2j * math.pi * x) for x in f])
    assert np.max(np.abs(np.array(r.gain_db) - 20 * np.log10(np.abs(h)))[f >= 0.1]) < 0.25
    assert r.peak_db < 0.15 and r.peak_hz < 0.2  # no resonance: the gain only falls


def test_only_the_longest_stretch_of_following_is_analysed(tmp_path):
    """Engaging for the first 10 s: the response covers the 36 s after it, not the whole
    bag (the engagement's blend is not the control law's response)."""
    bag = write_bag(tmp_path / "late", sweep_entries(2, following_from=10.0))
    r = compute_metrics(load_session(bag)).frequency_response["knee"]
    assert 33.0 < r.seconds < 36.5


def test_a_single_frequency_exercise_has_no_frequency_response(tmp_path):
    bag = write_bag(tmp_path / "sine", exercise_session(START_NS, duration=6.0, rate=100.0,
                                                         patient_effort=False))
    m = compute_metrics(load_session(bag))
    assert m.frequency_response == {}
    text = "\n".join(_frequency_markdown(m))
    assert "## Frequency response" in text and "Not measured" in text


def test_the_report_has_the_frequency_response_section_and_figure(second_order_bag, tmp_path):
    report = make_report(second_order_bag, tmp_path / "out")
    text = report.markdown.read_text()
    section = text.split("## Frequency response", 1)[1].split("\n## ", 1)[0]
    row = next(line for line in section.splitlines() if line.startswith("| knee"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert float(cells[3]) == pytest.approx(1.45, abs=0.02)  # bandwidth, Hz
    gain_1hz = float(cells[8].split(" dB")[0])  # at the natural frequency: 1/(2ζ) = 4.4 dB
    assert gain_1hz == pytest.approx(20 * math.log10(1 / (2 * ZETA)), abs=0.2)
    assert (tmp_path / "out" / "frequency_response.png").stat().st_size > 10_000
    assert "frequency_response" in report.metrics.to_dict()


def test_the_tukey_window_is_flat_in_the_middle_and_zero_at_the_ends():
    w = tukey(101, 0.5)
    assert w[0] == 0.0 and w[-1] == pytest.approx(0.0) and np.all(w[26:75] == 1.0)
    assert w[12] == pytest.approx(0.5, abs=0.05)


def test_the_tracking_plot_band_is_the_rms_while_following(tmp_path):
    """Issue 21: the band was the whole-session RMS (14.7° with the engagement from rest
    around a ±2.7° error). Engaging for 10 s with the slave 20° away, then following 0.5°
    off: the band is the 0.5°; without controller statuses it is the whole session's."""
    entries = []
    for i in range(int(20 * RATE)):
        ns = START_NS + round(i / RATE * 1e9)
        offset = math.radians(20.0 if i < 10 * RATE else 0.5)
        entries.append(("/master/joint_states", ns, joint_state(ns, ["knee"], [0.8], [0.0])))
        entries.append(("/slave/joint_states", ns + 300_000,
                        joint_state(ns, ["knee"], [0.8 + offset], [0.0])))
    statuses = [e for e in sweep_entries(2, seconds=20.0, following_from=10.5)
                if e[0] == "/diagnostics"]
    following = compute_metrics(load_session(write_bag(tmp_path / "a", entries + statuses)))
    rms, label = tracking_band(following.joints["knee"])
    assert rms == pytest.approx(0.5, abs=1e-6) and "while following" in label
    whole = compute_metrics(load_session(write_bag(tmp_path / "b", entries)))
    rms, label = tracking_band(whole.joints["knee"])
    assert rms > 10.0 and "whole session" in label
