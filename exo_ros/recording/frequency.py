"""The slave's frequency response to the master, from their recorded joint positions alone.

Why: a tracking RMS says how far the slave is from the master, not why. The control engineer's
picture is the transfer function H(f) = Q_slave(f) / Q_master(f) per joint: its gain (dB) shows
the PD law's overshoot (|H| ≈ 1 + I·ω²/Kp below the resonance without the inertia feedforward),
the resonance peak and the bandwidth, its phase the loop's delay. A master that sweeps its
frequency (the `chirp` exercise) excites every frequency in turn, so one session gives the
whole curve.

Method (numpy only): both positions on a uniform grid (the slave's median period; the master
linearly interpolated), each minus its mean, tapered by the same Tukey window (25 % cosine
edges); their Fourier transforms (zero-padded FFT) taken at the bins nearest to log-spaced
frequencies, and divided. Frequencies are kept where the master has energy: |Q_master(f)|·√f
(its spectrum per log-frequency, flat for a log sweep) at least `ENERGY_FRACTION` of its
largest value over the analysis band, 0.02 Hz (at least two periods in the record) to 10 Hz or
a tenth of the sample rate. A session whose master excites less than `MIN_BAND_RATIO` (two
octaves), or moves less than `MIN_EXCURSION`, has no frequency response: a single-frequency
exercise gives one point, not a curve. For a linear system whose output has settled by the
record's end the ratio is exact; the window makes the record's edges (motion already in
progress) negligible.

Bandwidth: the lowest frequency at which the gain falls below −3 dB (linear in log f between the
points around it), NaN when it never does in the band. Peak: the largest gain and where.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ENERGY_FRACTION", "MIN_BAND_RATIO", "FrequencyResponse", "frequency_response",
           "tukey"]

#: A frequency is analysed where the master's spectrum is at least this fraction of its peak.
ENERGY_FRACTION = 0.2
#: The excited band must span at least this ratio (f_max / f_min) to be a response.
MIN_BAND_RATIO = 4.0
#: Lowest frequency looked at (Hz) and the candidates per decade.
MIN_FREQUENCY_HZ = 0.02
MAX_FREQUENCY_HZ = 10.0
#: A master moving less than this (rad, 0.2°; an encoder's noise at rest) excites nothing.
MIN_EXCURSION = math.radians(0.2)
POINTS_PER_DECADE = 40


@dataclass(frozen=True)
class FrequencyResponse:
    """One joint's slave/master response: per frequency (Hz) the gain (dB) and phase (deg,
    unwrapped, negative = the slave lags), the −3 dB bandwidth and the peak.
    """

    joint: str
    frequency_hz: tuple[float, ...]
    gain_db: tuple[float, ...]
    phase_deg: tuple[float, ...]
    bandwidth_hz: float  # NaN: the gain never falls below −3 dB in the band
    peak_db: float
    peak_hz: float
    seconds: float  # length of the record analysed


def tukey(n: int, fraction: float = 0.25) -> np.ndarray:
    """Tukey window of `n` points: flat, with raised-cosine edges over `fraction` of it."""
    if n < 2 or fraction <= 0.0:
        return np.ones(max(n, 0))
    x = np.linspace(0.0, 1.0, n)
    w = np.ones(n)
    edge = fraction / 2.0
    lo, hi = x < edge, x > 1.0 - edge
    w[lo] = 0.5 * (1.0 - np.cos(np.pi * x[lo] / edge))
    w[hi] = 0.5 * (1.0 - np.cos(np.pi * (1.0 - x[hi]) / edge))
    return w


def _spectra(period: float, freqs: np.ndarray, *signals: np.ndarray
             ) -> tuple[np.ndarray, list[np.ndarray]]:
    """(the frequencies used, X(f) = Σ x_k e^{−j2πf k dt} dt of each signal there): the
    zero-padded FFT's bins nearest to `freqs` (the DTFT exactly, at the bins' frequencies;
    padded so that neighbouring log-spaced points get distinct bins).
    """
    n = len(signals[0])
    spacing = float(freqs[0]) * (10 ** (1.0 / POINTS_PER_DECADE) - 1.0) / 2.0
    nfft = 1 << max(int(n).bit_length(), math.ceil(math.log2(1.0 / (spacing * period))))
    bins = np.unique(np.rint(freqs * nfft * period).astype(np.int64))
    bins = bins[bins > 0]
    return bins / (nfft * period), [np.fft.rfft(x, nfft)[bins] * period for x in signals]


def _crossing(freqs: np.ndarray, gain_db: np.ndarray, level: float) -> float:
    """The lowest frequency where `gain_db` falls below `level` (log-linear), else NaN."""
    below = np.nonzero(gain_db < level)[0]
    if len(below) == 0:
        return math.nan
    i = int(below[0])
    if i == 0:
        return float(freqs[0])
    g0, g1 = gain_db[i - 1], gain_db[i]
    s = (g0 - level) / (g0 - g1)
    return float(10 ** (math.log10(freqs[i - 1]) + s * math.log10(freqs[i] / freqs[i - 1])))


def frequency_response(joint: str, t: np.ndarray, master: np.ndarray, slave: np.ndarray
                       ) -> FrequencyResponse | None:
    """The response of `slave` to `master` (positions, rad) sampled at times `t` (s, sorted,
    uniform enough: they are resampled on their median period); None when the master does not
    excite at least `MIN_BAND_RATIO` of bandwidth or the record is too short.
    """
    t = np.asarray(t, dtype=float)
    keep = np.isfinite(master) & np.isfinite(slave) & np.isfinite(t)
    t, master, slave = t[keep], np.asarray(master)[keep], np.asarray(slave)[keep]
    if len(t) < 64:
        return None
    period = float(np.median(np.diff(t)))
    if not period > 0.0 or float(np.ptp(master)) < MIN_EXCURSION:
        return None
    grid = np.arange(t[0], t[-1], period)
    m = np.interp(grid, t, master)
    s = np.interp(grid, t, slave)
    w = tukey(len(grid))
    m = (m - np.average(m, weights=w)) * w
    s = (s - np.average(s, weights=w)) * w
    seconds = len(grid) * period
    f_lo = max(MIN_FREQUENCY_HZ, 2.0 / seconds)
    f_hi = min(MAX_FREQUENCY_HZ, 0.1 / period)
    if not f_hi > f_lo * MIN_BAND_RATIO:
        return None
    n = max(2, int(POINTS_PER_DECADE * math.log10(f_hi / f_lo)) + 1)
    freqs, (xm, xs) = _spectra(period, np.logspace(math.log10(f_lo), math.log10(f_hi), n),
                               m, s)
    n = len(freqs)
    energy = np.abs(xm) * np.sqrt(freqs)  # per log-frequency: flat for a log sweep
    excited = energy >= ENERGY_FRACTION * float(np.max(energy))
    idx = np.nonzero(excited)[0]
    # the contiguous band around the strongest frequency
    top = int(np.argmax(energy))
    lo = hi = top
    while lo > 0 and excited[lo - 1]:
        lo -= 1
    while hi < n - 1 and excited[hi + 1]:
        hi += 1
    if len(idx) == 0 or freqs[hi] < MIN_BAND_RATIO * freqs[lo]:
        return None
    band = freqs[lo:hi + 1]
    h = xs[lo:hi + 1] / xm[lo:hi + 1]
    gain = 20.0 * np.log10(np.abs(h))
    phase = np.degrees(np.unwrap(np.angle(h)))
    phase -= 360.0 * round(float(phase[0]) / 360.0)  # the first point within ±180°
    i_peak = int(np.argmax(gain))
    return FrequencyResponse(
        joint=joint, frequency_hz=tuple(float(f) for f in band),
        gain_db=tuple(float(g) for g in gain), phase_deg=tuple(float(p) for p in phase),
        bandwidth_hz=_crossing(band, gain, -3.0), peak_db=float(gain[i_peak]),
        peak_hz=float(band[i_peak]), seconds=seconds)
