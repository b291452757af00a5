"""The synthetic co-speech data: determinism, splits, window layout, and the audio -> gesture
association the whole course relies on (motion beats land on the audio's stressed onsets)."""

import numpy as np
import pytest
import torch

from diffgesture_lite.data import (
    AUDIO_LEN,
    FPS,
    MAX_STRESSED_ONSETS,
    N_POSES,
    SR,
    STRIDE,
    SyntheticCoSpeech,
    _train_mean,
    clear_caches,
    make_talk,
    train_mean_dir,
    window_stressed_onsets,
)
from diffgesture_lite.metrics import motion_beats
from diffgesture_lite.skeleton import TED_GESTURE

WINDOW_SECONDS = N_POSES / FPS

FIELDS = ("audio", "poses", "words", "speaker", "stressed_onsets", "talk_index", "start_frame")


def _assert_same(a: SyntheticCoSpeech, b: SyntheticCoSpeech):
    for f in FIELDS:
        torch.testing.assert_close(getattr(a, f), getattr(b, f), rtol=0, atol=0, equal_nan=True)


# ----------------------------------------------------------------------------------------------
# determinism and splits
# ----------------------------------------------------------------------------------------------


def test_same_seed_same_tensors():
    zero = torch.zeros(27)  # skip the training-mean computation for an unusual seed
    a = SyntheticCoSpeech("val", n_talks=2, seed=3, mean_dir=zero)
    b = SyntheticCoSpeech("val", n_talks=2, seed=3, mean_dir=zero)
    _assert_same(a, b)


def test_different_seeds_differ():
    zero = torch.zeros(27)
    a = SyntheticCoSpeech("val", n_talks=2, seed=3, mean_dir=zero)
    b = SyntheticCoSpeech("val", n_talks=2, seed=4, mean_dir=zero)
    for f in ("audio", "poses"):
        x, y = getattr(a, f), getattr(b, f)
        n = min(len(x), len(y))
        assert not torch.equal(x[:n], y[:n]), f


def test_train_mean_is_deterministic():
    first = train_mean_dir("ted_gesture", seed=0)
    clear_caches()                          # the second call must rebuild, not hit the lru_cache
    assert _train_mean.cache_info().currsize == 0
    again = train_mean_dir("ted_gesture", seed=0)
    assert _train_mean.cache_info().misses == 1 and _train_mean.cache_info().hits == 0
    torch.testing.assert_close(again, first, rtol=0, atol=0)   # a cold rebuild repeats bit for bit
    # ... and it is the mean of the 48 training talks, recomputed here from make_talk in float64.
    # The package averages n = 11,520 float32 frames; a sequential float32 sum of n unit-bounded
    # terms is off by at most n * 2^-24 (~7e-4) before the division (measured: 8e-5).
    frames = np.concatenate([make_talk(i, "train", with_audio=False).dirs for i in range(48)]).astype(np.float64)
    np.testing.assert_allclose(again.numpy(), frames.mean(0), rtol=0, atol=len(frames) * 2.0 ** -24)


def test_train_mean_follows_its_arguments():
    # a small configuration, recomputed independently: n_talks, seconds and seed all enter
    kw = dict(seconds=5.0, n_talks=3)
    for seed in (0, 1):
        frames = np.concatenate([make_talk(i, "train", seconds=5.0, seed=seed, with_audio=False).dirs
                                 for i in range(3)]).astype(np.float64)
        np.testing.assert_allclose(train_mean_dir(seed=seed, **kw).numpy(), frames.mean(0), rtol=0, atol=1e-5)
    assert (train_mean_dir(seed=0, **kw) - train_mean_dir(seed=1, **kw)).abs().max() > 1e-2


def test_splits_share_no_talk():
    talks = {(split, k): make_talk(k, split) for split in ("train", "val", "test") for k in range(3)}
    keys = list(talks)
    for i, ki in enumerate(keys):
        for kj in keys[i + 1:]:
            a, b = talks[ki], talks[kj]
            n = min(len(a.audio), len(b.audio))
            assert not np.allclose(a.audio[:n], b.audio[:n]), (ki, kj)
            m = min(len(a.dirs), len(b.dirs))
            assert not np.allclose(a.dirs[:m], b.dirs[:m]), (ki, kj)


def test_dataset_talks_are_make_talk(small_split):
    for k, talk in enumerate(small_split.talks):
        ref = make_talk(k, "val")
        np.testing.assert_array_equal(talk.audio, ref.audio)
        np.testing.assert_array_equal(talk.dirs, ref.dirs)


def test_test_split_windows_never_appear_in_train(train_split, test_split):
    # every test window's audio differs from every training window's (compare a cheap summary first)
    tr = train_split.audio[:, :2000].double()
    te = test_split.audio[:, :2000].double()
    d = torch.cdist(te, tr)  # (W_test, W_train)
    assert d.min() > 1e-3


# ----------------------------------------------------------------------------------------------
# window layout
# ----------------------------------------------------------------------------------------------


def test_item_shapes_and_dtypes(small_split):
    item = small_split[0]
    assert item["audio"].shape == (AUDIO_LEN,) and item["audio"].dtype == torch.float32
    assert item["poses"].shape == (N_POSES, 27) and item["poses"].dtype == torch.float32
    assert item["words"].shape == (N_POSES,) and item["words"].dtype == torch.long
    assert item["speaker"].shape == () and item["speaker"].dtype == torch.long
    assert item["stressed_onsets"].shape == (MAX_STRESSED_ONSETS,)
    assert AUDIO_LEN == 36267 and N_POSES == 34
    for v in (item["audio"], item["poses"]):
        assert torch.isfinite(v).all()
    batch = small_split.batch(torch.tensor([0, 3, 5]))
    assert set(batch) == {"audio", "poses", "words", "speaker"}
    assert batch["poses"].shape == (3, N_POSES, 27) and batch["audio"].shape == (3, AUDIO_LEN)
    with pytest.raises(IndexError):
        small_split[len(small_split)]


def test_expressive_poses():
    ds = SyntheticCoSpeech("val", "ted_expressive", n_talks=1)
    assert ds[0]["poses"].shape == (N_POSES, 126)
    assert ds.poses.shape[1:] == (N_POSES, 126)
    dirs = ds.dirs(ds.poses).reshape(len(ds), N_POSES, 42, 3)
    torch.testing.assert_close(dirs.norm(dim=-1), torch.ones(len(ds), N_POSES, 42), atol=1e-5, rtol=0)


def test_windows_per_talk(small_split):
    for stride, ds in ((STRIDE, small_split), (7, SyntheticCoSpeech("val", n_talks=2, stride=7))):
        counts = torch.bincount(ds.talk_index, minlength=len(ds.talks))
        for k, talk in enumerate(ds.talks):
            T = len(talk.dirs)
            assert counts[k] == (T - N_POSES) // stride + 1
            starts = ds.start_frame[ds.talk_index == k]
            assert torch.equal(starts, torch.arange(0, T - N_POSES + 1, stride))


def test_windows_are_cut_from_their_talk(small_split):
    ds = small_split
    for w in (0, 7, len(ds) - 1):
        talk, s = ds.talks[int(ds.talk_index[w])], int(ds.start_frame[w])
        a0 = int(round(s * SR / FPS))
        np.testing.assert_array_equal(ds.audio[w].numpy(), talk.audio[a0:a0 + AUDIO_LEN])
        torch.testing.assert_close(ds.poses[w] + ds.mean_dir, torch.from_numpy(talk.dirs[s:s + N_POSES]))
        # ds.dirs() undoes the mean subtraction and gives unit directions
        torch.testing.assert_close(ds.dirs(ds.poses[w]), torch.from_numpy(talk.dirs[s:s + N_POSES]),
                                   atol=1e-5, rtol=0)
        expected = talk.stressed_onsets[(talk.stressed_onsets >= s / FPS)
                                        & (talk.stressed_onsets < s / FPS + WINDOW_SECONDS)] - s / FPS
        np.testing.assert_allclose(window_stressed_onsets(ds[w]), expected, atol=1e-5)


def test_mean_subtraction(train_split):
    ds = train_split
    # the mean direction is the mean over every frame of every training talk ...
    frames = np.concatenate([t.dirs for t in ds.talks]).astype(np.float64)
    # (the package averages ~16k float32 frames, so allow float32 accumulation error)
    np.testing.assert_allclose(ds.mean_dir.numpy(), frames.mean(0), atol=1e-3, rtol=0)
    # ... so the training windows are centred: overlapping windows weigh talk edges a little less,
    # which leaves each dimension's mean a small fraction of its spread (measured: <= 0.02 std)
    p = ds.poses.double().reshape(-1, ds.poses.shape[-1])
    assert (p.mean(0).abs() / p.std(0)).max() < 0.1


def test_onsets_lie_inside_their_window(test_split):
    n = 0
    for w in range(len(test_split)):
        o = window_stressed_onsets(test_split[w])
        assert np.all(o >= 0) and np.all(o < WINDOW_SECONDS)
        assert np.all(np.diff(o) > 0)
        n += len(o)
    assert n > len(test_split)  # more than one stressed onset per window on average


@pytest.mark.parametrize("kwargs, match", [
    (dict(split="dev"), "split"),
    (dict(split="val", skeleton="ted_dance"), "skeleton"),
    (dict(split="val", n_talks=0), "n_talks"),
    (dict(split="val", n_talks=-2), "n_talks"),
    (dict(split="val", n_talks=2.5), "n_talks"),
    (dict(split="val", n_talks=1, stride=0), "stride"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SyntheticCoSpeech(**kwargs)


def test_make_talk_bad_arguments():
    with pytest.raises(ValueError, match="seconds"):
        make_talk(0, "val", seconds=1.0)
    with pytest.raises(ValueError, match="index"):
        make_talk(-1, "val")
    with pytest.raises(ValueError, match="split"):
        make_talk(0, "dev")


def test_mean_dir_wrong_dim_raises():
    with pytest.raises(ValueError, match="27"):
        SyntheticCoSpeech("val", n_talks=1, mean_dir=torch.zeros(26))


# ----------------------------------------------------------------------------------------------
# the audio -> gesture association
# ----------------------------------------------------------------------------------------------


def _motion_beats(dirs: np.ndarray, mean_change: np.ndarray, pairs, threshold: float) -> list:
    """docs/paper.md's BC motion beats, written out independently of the package's metrics.

    dirs (W, 34, pose_dim) unit directions. Per frame, the angle between each bone pair; its
    frame-to-frame |change| / pi divided by the pair's mean change, averaged over pairs: c[t] is
    the change from frame t-1 to t (t = 1..33). A beat is a frame t in 2..32 where c has a strict
    local minimum that drops by >= threshold to a neighbour; its time is t / 15.
    """
    W, T, C = dirs.shape
    v = dirs.reshape(W, T, C // 3, 3)
    ang = np.stack([np.arccos(np.clip((v[..., i, :] * v[..., j, :]).sum(-1), -1, 1)) for i, j in pairs], -1)
    change = np.abs(np.diff(ang, axis=1)) / np.pi      # (W, T-1, P); index k = frame k+1
    c = (change / mean_change).mean(-1)                # (W, T-1)
    out = []
    for row in c:
        beats = [t / FPS for t in range(2, T - 1)
                 if row[t - 1] < row[t - 2] and row[t - 1] < row[t]
                 and max(row[t - 2], row[t]) - row[t - 1] >= threshold]
        out.append(np.array(beats))
    return out


def _mean_nearest(a: np.ndarray, b: np.ndarray) -> float:
    """Mean over a of the distance to the nearest element of b."""
    return float(np.abs(a[:, None] - b[None, :]).min(1).mean())


@pytest.fixture(scope="module")
def beats_and_onsets(train_split, test_split):
    sk = TED_GESTURE
    pairs = sk.bc_bone_pairs
    train_dirs = train_split.dirs(train_split.poses).double().numpy()
    v = train_dirs.reshape(*train_dirs.shape[:2], sk.n_bones, 3)
    ang = np.stack([np.arccos(np.clip((v[..., i, :] * v[..., j, :]).sum(-1), -1, 1)) for i, j in pairs], -1)
    mean_change = (np.abs(np.diff(ang, axis=1)) / np.pi).reshape(-1, len(pairs)).mean(0)  # BC's normaliser
    dirs = test_split.dirs(test_split.poses).double().numpy()
    beats = _motion_beats(dirs, mean_change, pairs, sk.bc_threshold)
    onsets = [window_stressed_onsets(test_split[w]) for w in range(len(test_split))]
    return beats, onsets, mean_change


def test_motion_beats_helper_matches_package(beats_and_onsets, test_split):
    beats, _, mean_change = beats_and_onsets
    pkg = motion_beats(test_split.dirs(test_split.poses), mean_change, "ted_gesture")
    assert len(pkg) == len(beats)
    for a, b in zip(pkg, beats):
        np.testing.assert_allclose(a, b)


def _paired(test_split, beats, onsets, direction):
    """Own vs mismatched distances, each window paired with the window half the split away
    (always another talk: 10 talks of 21 windows, so 5 talks later)."""
    W = len(test_split)
    talk = test_split.talk_index.numpy()
    own, mis = [], []
    for w in range(W):
        p = (w + W // 2) % W
        assert talk[p] != talk[w]
        b, o, op = beats[w], onsets[w], onsets[p]
        if len(b) == 0 or len(o) == 0 or len(op) == 0:
            continue
        if direction == "beat_to_onset":   # each motion beat to the nearest stressed onset
            own.append(_mean_nearest(b, o))
            mis.append(_mean_nearest(b, op))
        else:                              # each stressed onset to the nearest motion beat (BC's way)
            own.append(_mean_nearest(o, b))
            mis.append(_mean_nearest(op, b))
    return np.array(own), np.array(mis)


# measured on the default test split (seed 0, 205 usable windows):
#   beat -> onset:  own 0.234 s, mismatched 0.325 s (ratio 0.72), paired z = 5.0
#   onset -> beat:  own 0.085 s, mismatched 0.192 s (ratio 0.44), paired z = 8.3
# The beat -> onset ratio cannot be much lower: BC's detector also fires on low-motion frames
# between strokes and in pauses (~4.6 beats per window against ~2.5 stressed onsets).
@pytest.mark.parametrize("direction, max_ratio", [("beat_to_onset", 0.85), ("onset_to_beat", 0.6)])
def test_motion_beats_follow_own_audio(beats_and_onsets, test_split, direction, max_ratio):
    beats, onsets, _ = beats_and_onsets
    assert len(test_split) >= 200
    own, mis = _paired(test_split, beats, onsets, direction)
    assert len(own) >= 200
    # a clear margin ...
    assert own.mean() < max_ratio * mis.mean(), (own.mean(), mis.mean())
    # ... and a paired test: the mean difference is more than 3 standard errors above zero
    d = mis - own
    z = d.mean() / (d.std(ddof=1) / np.sqrt(len(d)))
    assert z > 3, z
