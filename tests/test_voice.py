"""The varied training voice (data.make_talk(voice="varied")): same talk, another speaker's sound."""

import numpy as np
import pytest

from diffgesture_lite.clip import SR
from diffgesture_lite.data import VOICES, SyntheticCoSpeech, make_talk
from diffgesture_lite.metrics import audio_beats


@pytest.fixture(scope="module")
def pairs():
    return [(make_talk(i, "val", seconds=8.0), make_talk(i, "val", seconds=8.0, voice="varied")) for i in range(6)]


def test_same_script_gestures_and_words(pairs):
    for plain, varied in pairs:
        np.testing.assert_array_equal(plain.dirs, varied.dirs)
        np.testing.assert_array_equal(plain.words, varied.words)
        np.testing.assert_array_equal(plain.onsets, varied.onsets)
        assert plain.speaker == varied.speaker and plain.audio.shape == varied.audio.shape
        assert np.corrcoef(plain.audio, varied.audio)[0, 1] < 0.2          # a different sound


def test_varied_voice_repeats_and_differs_between_talks(pairs):
    again = make_talk(0, "val", seconds=8.0, voice="varied")
    np.testing.assert_array_equal(again.audio, pairs[0][1].audio)
    # each talk draws its own pitch: the spectral peaks of the voiced parts differ between talks
    def f0_estimate(y):
        spec = np.abs(np.fft.rfft(y[: 4 * SR]))
        f = np.fft.rfftfreq(4 * SR, 1 / SR)
        band = (f > 60) & (f < 400)
        return f[band][np.argmax(spec[band])]
    assert len({round(f0_estimate(v.audio), -1) for _, v in pairs}) >= 3


def test_varied_voice_is_wider_band_and_keeps_the_stressed_onsets(pairs):
    hi_plain, hi_varied, hits = [], [], []
    for plain, varied in pairs:
        for y, out in ((plain.audio, hi_plain), (varied.audio, hi_varied)):
            spec = np.abs(np.fft.rfft(y)) ** 2
            f = np.fft.rfftfreq(len(y), 1 / SR)
            out.append(spec[(f > 3000) & (f < 7000)].sum() / spec.sum())
        on = audio_beats(varied.audio)[0]
        d = np.abs(varied.stressed_onsets[:, None] - on[None, :]).min(1)
        hits.append((d < 0.05).mean())
    # formants up to 3.3 kHz, harmonics to 5.5 kHz and fricatives: at least twice the plain voice's
    # share of energy above 3 kHz (measured 3.4x on these talks; the plain voice has only its
    # bursts and room noise there, its ten harmonics stop near 2.3 kHz)
    assert np.mean(hi_varied) > 2 * np.mean(hi_plain), (np.mean(hi_varied), np.mean(hi_plain))
    # the gestures' beat strokes land on stressed onsets, so the audio must still mark most of them
    # (plain voice: about 0.9; varied: about 0.75, because a fricative or a soft attack moves it)
    assert np.mean(hits) > 0.6, hits
    assert all(np.abs(v.audio).max() < 2.0 for _, v in pairs)


def test_dataset_voice_and_errors():
    ds = SyntheticCoSpeech("val", n_talks=1, voice="varied")
    assert ds.voice == "varied" and "voice='varied'" in repr(ds) and VOICES == ("plain", "varied")
    np.testing.assert_array_equal(ds.talks[0].audio, make_talk(0, "val", voice="varied").audio)
    with pytest.raises(ValueError, match="unknown voice 'robot'"):
        make_talk(0, "val", voice="robot")
    with pytest.raises(ValueError, match="expected one of"):
        SyntheticCoSpeech("val", n_talks=1, voice="Plain")
