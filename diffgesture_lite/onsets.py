"""Audio onsets as librosa finds them (``librosa.onset.onset_detect`` with its defaults), in numpy.

BC (:func:`~diffgesture_lite.metrics.beat_consistency`) scores motion beats against the audio's
onsets, which the authors detect with librosa. librosa's detector compiles numba code the first
time a process imports ``librosa.core`` or ``librosa.util`` in a fresh environment (numba caches
it beside librosa's sources only where that folder can be written). The same computation in numpy and scipy needs no compilation, so the demo and the
explorer's first answer do not wait for it. ``tests/test_onsets.py`` checks that the onsets are
librosa's, frame for frame, and that each step equals librosa's own function.

The detector (Böck & Widmer 2013's spectral flux, as librosa defaults it), one step per function:

1. :func:`mel_power`: the power spectrogram |STFT|^2 (Hann window of 2048 samples, hop 512,
   centred with zero padding) through 128 Slaney mel filters up to sr / 2: (n_mels, n_frames);
2. :func:`onset_strength`: the spectral flux of its decibels, ``mean_f max(0, S_dB[f, n] -
   S_dB[f, n - 1])``, shifted right by ``1 + n_fft // (2 hop)`` frames so that a frame's flux sits
   at its centre: (n_frames,);
3. :func:`peak_pick`: after min-max normalisation, frame n is an onset if it is the maximum of
   the frames up to 30 ms before it, at least 0.07 above the mean of the frames within 100 ms of
   it, and at least 30 ms after the previous onset (durations in whole hops, rounded down as
   librosa does: at 16 kHz a hop is 32 ms, so the first and last conditions are always met);
4. :func:`onset_detect`: the onsets' times, frame * hop / sr seconds.
"""

from __future__ import annotations

import numpy as np

__all__ = ["N_FFT", "HOP", "N_MELS", "hann", "mel_filters", "mel_power", "onset_strength", "peak_pick", "onset_detect"]

N_FFT = 2048          # librosa's defaults
HOP = 512
N_MELS = 128
TOP_DB = 80.0         # power_to_db: floor 80 dB below the peak
AMIN = 1e-10


# ----------------------------------------------------------------------------------------------
# the mel power spectrogram
# ----------------------------------------------------------------------------------------------


def _hz_to_mel(f):
    """Slaney's mel scale: linear (200 / 3 Hz per mel) below 1 kHz, logarithmic above."""
    f = np.asanyarray(f)
    f_sp, min_log_hz = 200.0 / 3, 1000.0
    mels = f / f_sp
    min_log_mel = min_log_hz / f_sp
    logstep = np.log(6.4) / 27.0
    if f.ndim:
        log_t = f >= min_log_hz
        mels[log_t] = min_log_mel + np.log(f[log_t] / min_log_hz) / logstep
    elif f >= min_log_hz:
        mels = min_log_mel + np.log(f / min_log_hz) / logstep
    return mels


def _mel_to_hz(m):
    m = np.asanyarray(m)
    f_sp, min_log_hz = 200.0 / 3, 1000.0
    freqs = f_sp * m
    min_log_mel = min_log_hz / f_sp
    logstep = np.log(6.4) / 27.0
    log_t = m >= min_log_mel
    freqs[log_t] = min_log_hz * np.exp(logstep * (m[log_t] - min_log_mel))
    return freqs


def mel_filters(sr: int, n_fft: int = N_FFT, n_mels: int = N_MELS) -> np.ndarray:
    """Triangular mel filters from 0 to sr / 2, each of unit area (Slaney): (n_mels, 1 + n_fft // 2)."""
    weights = np.zeros((n_mels, 1 + n_fft // 2), dtype=np.float32)
    fft_f = np.fft.rfftfreq(n=n_fft, d=1.0 / sr)                                   # (1 + n_fft // 2,)
    mel_f = _mel_to_hz(np.linspace(_hz_to_mel(0.0), _hz_to_mel(float(sr) / 2), n_mels + 2))  # band edges
    fdiff = np.diff(mel_f)
    ramps = np.subtract.outer(mel_f, fft_f)                                        # (n_mels + 2, bins)
    for i in range(n_mels):
        # rising edge from band i to i + 1, falling edge from i + 1 to i + 2
        weights[i] = np.maximum(0, np.minimum(-ramps[i] / fdiff[i], ramps[i + 2] / fdiff[i + 1]))
    weights *= (2.0 / (mel_f[2: n_mels + 2] - mel_f[:n_mels]))[:, np.newaxis]    # unit area per filter
    return weights


_FILTERS: dict[tuple[int, int, int], np.ndarray] = {}


def hann(n: int) -> np.ndarray:
    """The periodic Hann window of n samples, 0.5 - 0.5 cos(2 pi k / n), computed as scipy's
    ``get_window("hann", n)`` computes it (so its values are the same; importing scipy.signal
    would cost a second)."""
    fac = np.linspace(-np.pi, np.pi, n + 1)                                        # one extra sample ...
    w = np.zeros(n + 1)
    for k, a in enumerate((0.5, 0.5)):
        w += a * np.cos(k * fac)
    return w[:-1]                                                                  # ... dropped: periodic


def mel_power(y, sr: int, n_fft: int = N_FFT, hop: int = HOP, n_mels: int = N_MELS) -> np.ndarray:
    """Mel power spectrogram of a waveform (S,): (n_mels, 1 + S // hop).

    |STFT|^2 of Hann-windowed frames of ``n_fft`` samples every ``hop``, centred (the signal
    zero-padded by n_fft / 2 on both sides), then the mel filters of :func:`mel_filters`.
    """
    y = np.asarray(y)
    frames = np.lib.stride_tricks.sliding_window_view(np.pad(y, n_fft // 2), n_fft)[::hop].T   # (n_fft, N)
    window = hann(n_fft)[:, None]                                                 # (n_fft, 1)
    # laid out as librosa lays it out (Fortran order), so that the sums below run in its order
    stft = np.zeros((1 + n_fft // 2, frames.shape[-1]), dtype=np.complex64, order="F")
    stft[...] = np.fft.rfft(window * frames, axis=-2)                             # (1 + n_fft // 2, N)
    power = np.abs(stft) ** 2.0
    key = (int(sr), n_fft, n_mels)
    if key not in _FILTERS:
        _FILTERS[key] = mel_filters(sr, n_fft, n_mels)
    return np.einsum("...ft,mf->...mt", power, _FILTERS[key], optimize=True)     # (n_mels, N)


# ----------------------------------------------------------------------------------------------
# onset strength and peak picking
# ----------------------------------------------------------------------------------------------


def onset_strength(y, sr: int, n_fft: int = N_FFT, hop: int = HOP) -> np.ndarray:
    """Spectral flux of the mel spectrogram in dB: (n_frames,), aligned with the frames' centres."""
    S = mel_power(y, sr, n_fft, hop)                                               # (n_mels, N)
    S = 10.0 * np.log10(np.maximum(AMIN, S))                                       # power to dB (ref 1)
    S -= 10.0 * np.log10(np.maximum(AMIN, 1.0))
    S = np.maximum(S, S.max() - TOP_DB)                                            # floor 80 dB down
    flux = np.maximum(0.0, S[..., 1:] - S[..., :-1])                               # (n_mels, N - 1)
    env = np.empty((1, flux.shape[-1]), order="F" if np.isfortran(flux) else "C", dtype=flux.dtype)
    env[0] = np.mean(flux, axis=-2)                                                # mean over bands
    env = np.pad(env, [(0, 0), (1 + n_fft // (2 * hop), 0)])                       # lag 1 + centring
    return env[0, : S.shape[-1]]                                                   # (N,)


def _mean(x: np.ndarray) -> float:
    """The mean as librosa's numba peak picker takes it: a float32 running sum, over the count."""
    return float(np.add.accumulate(x, dtype=x.dtype)[-1]) / x.size


def peak_pick(x, pre_max: int, post_max: int, pre_avg: int, post_avg: int, delta: float, wait: int) -> np.ndarray:
    """Frames n that are the maximum of x[n - pre_max : n + post_max], at least ``delta`` above the
    mean of x[n - pre_avg : n + post_avg], and more than ``wait`` frames after the previous one."""
    x = np.asarray(x)
    n_frames = x.shape[0]
    peaks = []
    n = 0
    if x[0] >= np.max(x[:min(post_max, n_frames)]) and x[0] >= _mean(x[:min(post_avg, n_frames)]) + delta:
        peaks.append(0)
        n = wait
    n += 1
    while n < n_frames:
        if x[n] == np.max(x[max(0, n - pre_max):min(n + post_max, n_frames)]) \
                and x[n] >= _mean(x[max(0, n - pre_avg):min(n + post_avg, n_frames)]) + delta:
            peaks.append(n)
            n += wait + 1
        else:
            n += 1
    return np.array(peaks, dtype=np.int64)


def onset_detect(y, sr: int, hop: int = HOP) -> np.ndarray:
    """Onset times (s) of a waveform (S,), as ``librosa.onset.onset_detect(y=y, sr=sr, units="time")``."""
    env = onset_strength(y, sr, hop=hop)
    env = env - np.min(env, keepdims=True, axis=-1)                                # normalised to 0..1
    env /= np.max(env, keepdims=True, axis=-1) + np.finfo(env.dtype).tiny
    if not env.any() or not np.all(np.isfinite(env)):
        return np.zeros(0)
    ms = lambda s, extra=0: int(np.ceil(s * sr // hop + extra))                    # librosa's frame counts
    frames = peak_pick(env, pre_max=ms(0.03), post_max=ms(0.0, 1), pre_avg=ms(0.10), post_avg=ms(0.10, 1),
                       delta=0.07, wait=ms(0.03))
    return (frames * hop).astype(int) / float(sr)
