"""data: building SyntheticCoSpeech windows on one core (target: 1,000 windows in < 5 s).

Times a fresh build of the train split (48 talks, 1,008 windows: talk synthesis with audio, the
training mean direction, windowing and stacking) with one torch/BLAS thread, and scales it to
1,000 windows. The cached training mean is cleared before each build so each one pays for it.
"""

from __future__ import annotations

from diffgesture_lite.data import DEFAULT_TALKS, SyntheticCoSpeech, clear_caches, make_talk

from .report import row
from .runner import Options
from .timing import num_threads, stats, time_once

TARGET_S = 5.0


def _fresh_build(n_talks: int | None) -> SyntheticCoSpeech:
    clear_caches()                            # the training mean is part of a cold build
    return SyntheticCoSpeech("train", n_talks=n_talks)


def run(opts: Options) -> dict:
    n_talks = opts.pick(None, 8)              # None: the default 48 talks
    repeats = opts.pick(3, 1)
    threads = opts.threads or 1
    with num_threads(threads):
        n_windows = len(_fresh_build(n_talks))  # warm-up (imports, numpy first calls)
        times = [time_once(lambda: _fresh_build(n_talks)) for _ in range(repeats)]
        # where the time goes: one talk with and without its audio
        talk_audio = stats([time_once(lambda i=i: make_talk(i, "train")) for i in range(3)])
        talk_motion = stats([time_once(lambda i=i: make_talk(i, "train", with_audio=False)) for i in range(3)])
    s = stats(times)
    per_1000 = s["median"] * 1000 / n_windows
    note = f"{threads} thread" + ("s" if threads > 1 else "")
    if opts.quick:
        note += f", extrapolated from {n_windows} windows"
    return {
        "settings": {"split": "train", "n_talks": n_talks or DEFAULT_TALKS["train"],
                     "windows": n_windows, "threads": threads, "repeats": repeats},
        "measurements": {"build_seconds": s, "seconds_per_1000_windows": per_1000,
                         "windows_per_second": n_windows / s["median"],
                         "talk_seconds_with_audio": talk_audio, "talk_seconds_motion_only": talk_motion},
        "rows": [
            row("1,000 windows", per_1000, "s", target=("<", TARGET_S), note=note),
            row("one 16 s talk (audio + motion)", talk_audio["median"] * 1e3, "ms"),
            row("one 16 s talk (motion only)", talk_motion["median"] * 1e3, "ms"),
        ],
    }
