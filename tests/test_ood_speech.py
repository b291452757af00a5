"""benchmarks.ood_speech: its two committed sets of speech, and what sets them apart (how dense
the onsets are, and so how much BC can show)."""

import numpy as np
import pytest
import soundfile as sf

from benchmarks import ood_speech


def test_every_set_holds_one_clip_per_voice_and_its_readme():
    for name, m in ood_speech.MATERIALS.items():
        files = sorted(p.stem for p in m["folder"].glob("*.wav"))
        assert files == sorted(v[0] for v in ood_speech.VOICES), name
        readme = (m["folder"] / "README.md").read_text()
        assert all(f"`{v[1]}`" in readme for v in ood_speech.VOICES), name
        for f in m["folder"].glob("*.wav"):
            info = sf.info(str(f))
            assert info.samplerate == 16000 and info.channels == 1, f


def test_paced_speech_has_sparser_onsets_than_dense():
    """The paced set exists for its sparser onsets: check it on the same texts in the same voices."""
    rates = {}
    for name, m in ood_speech.MATERIALS.items():
        r = []
        for voice in ("us_male", "gb_female_reverb", "scottish_noisy"):
            y, sr = sf.read(str(m["folder"] / f"{voice}.wav"), dtype="float32")
            onsets, strength = ood_speech.onsets_and_strength(y, sr)
            assert onsets.shape == strength.shape and len(onsets) > 10
            r.append(len(onsets) / (len(y) / sr))
        rates[name] = np.array(r)
    assert (rates["paced"] < 0.85 * rates["dense"]).all(), rates      # every voice, not only on average
    assert 3 < rates["paced"].mean() < 7 and rates["dense"].mean() > 6, rates


def test_bad_set_names_and_gaps_are_refused(monkeypatch, tmp_path):
    with pytest.raises(ValueError, match="unknown material 'fast'; expected one of"):
        ood_speech.material("fast")
    monkeypatch.setitem(ood_speech.MATERIALS, "odd", dict(ood_speech.MATERIALS["paced"], word_gap_ms=155))
    with pytest.raises(ValueError, match="units of 10 ms, got 155"):
        ood_speech.make_material("odd", out=tmp_path / "odd")
    assert not (tmp_path / "odd").exists()


def test_other_clip_is_the_next_one_cut_or_looped():
    audios = [np.arange(5.0), np.arange(3.0) + 10, np.arange(8.0) + 20]
    np.testing.assert_array_equal(ood_speech.other_clip(audios, 0), [10, 11, 12, 10, 11])
    np.testing.assert_array_equal(ood_speech.other_clip(audios, 1), [20, 21, 22])
    assert len(ood_speech.other_clip(audios, 2)) == 8 and ood_speech.other_clip(audios, 2)[0] == 0
