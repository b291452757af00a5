"""performed_by / swapped_script_poses: the oracle of the "other window's audio" control."""

import numpy as np
import pytest
import torch

from diffgesture_lite.data import SyntheticCoSpeech, make_talk, performed_by
from diffgesture_lite.metrics import beat_consistency, mean_angle_change


def test_own_script_is_the_talk_itself():
    for i in (0, 4):
        np.testing.assert_array_equal(performed_by(i, i, "val", seconds=6.0), make_talk(i, "val", seconds=6.0).dirs)


def test_strokes_follow_the_script_and_the_style_follows_the_speaker():
    a, b = make_talk(0, "val", seconds=8.0), make_talk(1, "val", seconds=8.0)
    swapped = performed_by(1, 0, "val", seconds=8.0)          # talk 1's script, talk 0's speaker
    mc = mean_angle_change(a.dirs[None], "ted_gesture")
    bc = {name: beat_consistency(swapped[None], mc, onsets=[o]) for name, o in
          (("script's onsets", b.stressed_onsets), ("speaker's own onsets", a.stressed_onsets))}
    assert bc["script's onsets"] > bc["speaker's own onsets"] + 0.2, bc
    # the rest pose is the speaker's: the mean pose is far closer to talk 0's than to talk 1's
    # (unless both talks have the same speaker)
    if a.speaker != b.speaker:
        d_own = np.abs(swapped.mean(0) - a.dirs.mean(0)).mean()
        d_other = np.abs(swapped.mean(0) - b.dirs.mean(0)).mean()
        assert d_own < 0.5 * d_other, (d_own, d_other)


def test_swapped_script_poses_keeps_the_seed_poses():
    ds = SyntheticCoSpeech("val", n_talks=4, talk_seconds=6.0)
    per_talk = len(ds) // 4
    sw = ds.swapped_script_poses(2 * per_talk)
    torch.testing.assert_close(sw[:, :4], ds.poses[:, :4])
    assert (sw[:, 4:] - ds.poses[:, 4:]).abs().amax() > 0.1
    torch.testing.assert_close(ds.swapped_script_poses(0), ds.poses)
    with pytest.raises(ValueError, match="multiple of the windows per talk"):
        ds.swapped_script_poses(per_talk + 1)
