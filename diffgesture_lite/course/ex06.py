"""Checkers of notebook 06, training and evaluation (solutions: ``notebooks/solutions/ex06.py``)."""

import numpy as np

from ..clip import FPS, N_POSES
from .checking import agree, close, exercise, one_test_talk, tensor


@exercise("06.1", "FGD between two diagonal Gaussians", "compute the Frechet distance yourself",
          refuses=("metrics.frechet_distance", "metrics.fgd"))
def _check_06_1(fn):
    from ..metrics import frechet_distance

    rng = np.random.default_rng(0)
    cases = {}
    for d in (1, 4, 16):
        mu1, mu2 = rng.normal(size=d), rng.normal(size=d)
        v1, v2 = rng.uniform(0.1, 2.0, d), rng.uniform(0.1, 2.0, d)
        for k, (a, b) in enumerate((((mu1, v1), (mu2, v2)), ((mu1, v1), (mu1, v1)), ((mu1, v1), (mu1, v2)))):
            cases[f"Frechet distance of two {d}-D diagonal Gaussians (pair {k + 1})"] = (*a, *b)
    agree(fn, lambda mu1, v1, mu2, v2: frechet_distance(mu1, np.diag(v1), mu2, np.diag(v2)), cases,
          rtol=1e-6, atol=1e-8)
    return "No matrix square root needed when the covariances are diagonal (they commute)."


def _windows_with_a_still_clip():
    """The test talk's 21 windows as unit directions, plus one frozen clip (no motion beats)."""
    from ..metrics import mean_angle_change

    ds = one_test_talk()
    dirs = ds.dirs(ds.poses).numpy()                                   # (21, 34, 27)
    dirs = np.concatenate([dirs, np.repeat(dirs[:1, :1], N_POSES, axis=1)])
    return dirs, mean_angle_change(dirs[:-1])


@exercise("06.2", "Beat consistency from beat times", "compute BC from the beat times yourself",
          refuses=("metrics.beat_consistency",))
def _check_06_2(fn):
    from ..metrics import beat_consistency, motion_beats

    dirs, mean_change = _windows_with_a_still_clip()
    mb = motion_beats(dirs, mean_change)
    for seed, sigma in ((0, 0.1), (1, 0.1), (2, 0.2)):
        rng = np.random.default_rng(seed)
        onsets = [np.sort(rng.uniform(0, N_POSES / FPS, rng.integers(0, 6))) for _ in dirs]
        onsets[0], onsets[-1] = np.zeros(0), np.array([0.5, 1.2])     # a clip without onsets; the still clip
        want = beat_consistency(dirs, mean_change, onsets=onsets, sigma=sigma)
        got = fn([o.copy() for o in onsets], [m.copy() for m in mb], sigma=sigma)
        close(got, want, f"BC of {len(dirs)} clips ({sum(map(len, onsets))} audio beats, sigma {sigma})",
              rtol=1e-9, atol=1e-12)
    return "Your BC is metrics.beat_consistency: a mean over audio beats, clips without motion beats skipped."


def _random_onsets(rng, k: int) -> np.ndarray:
    while True:
        o = np.sort(rng.uniform(0.3, 2.0, k))
        if np.all(np.diff(o) >= 0.4):
            return o


@exercise("06.3", "A motion that hits the beats", "build the motion yourself",
          refuses=("data.performed_at", "data.performed_by"))
def _check_06_3(fn):
    from ..metrics import beat_consistency, motion_beats
    from ..skeleton import TED_GESTURE

    _, mean_change = _windows_with_a_still_clip()
    rng = np.random.default_rng(0)
    scores = []
    for k in (2, 3, 4):
        onsets = _random_onsets(rng, k)
        what = f"for onsets {np.round(onsets, 2).tolist()} s"
        d = tensor(fn(onsets.copy()), f"your motion {what}", shape=(N_POSES, TED_GESTURE.pose_dim)).numpy()
        if not np.isfinite(d).all():
            raise AssertionError(f"{what}: expected finite direction vectors, your motion has NaN or infinite values")
        norms = np.linalg.norm(d.reshape(N_POSES, TED_GESTURE.n_bones, 3), axis=-1)
        if np.abs(norms - 1).max() > 1e-3:
            raise AssertionError(f"{what}: expected unit bone directions, got norms {norms.min():.3f}..{norms.max():.3f}")
        beats = motion_beats(d[None], mean_change)[0]
        if len(beats) == 0:
            raise AssertionError(f"{what}: expected a motion beat on each onset, your motion has none (no dip in "
                                 "the arms' angle change)")
        if len(beats) > k + 1:
            raise AssertionError(f"{what}: expected at most {k + 1} motion beats for {k} onsets (a tremble scores BC "
                                 f"too), got {len(beats)}")
        bc = beat_consistency(d[None], mean_change, onsets=[onsets])
        if bc < 0.7:
            raise AssertionError(f"{what}: BC {bc:.2f}, expected at least 0.7 (your motion beats at "
                                 f"{np.round(beats, 2).tolist()} s)")
        scores.append(bc)
    return f"BC {', '.join(f'{s:.2f}' for s in scores)} with no more motion beats than onsets (plus one)."
