"""Checkers of notebook 01, data and skeleton (solutions: ``notebooks/solutions/ex01.py``)."""

import torch

from ..clip import N_POSES
from .checking import agree, close, exercise, pair, randn, tensor


@exercise("01.1", "Bone directions from joint positions", "compute the bone directions yourself",
          refuses=("skeleton.joints_to_dirs",))
def _check_01_1(fn):
    from ..skeleton import TED_EXPRESSIVE, TED_GESTURE, joints_to_dirs

    cases = {}
    for k, (sk, lead) in enumerate(((TED_GESTURE, (5,)), (TED_GESTURE, (2, 7)), (TED_EXPRESSIVE, (3,)))):
        joints = randn(*lead, sk.n_joints, 3, seed=k)
        cases[f"directions of {sk.name} joints of shape {tuple(joints.shape)}"] = (joints, sk)
    agree(fn, joints_to_dirs, cases, rtol=1e-4, atol=1e-5)
    return "Walking the bones (dirs_to_joints) and reading them back (yours) undo each other."


@exercise("01.2", "Mirror a pose, left to right", "mirror the pose yourself")
def _check_01_2(fn):
    from ..data import make_talk
    from ..skeleton import TED_GESTURE, dirs_to_joints, normalize_dirs

    sk = TED_GESTURE
    names = sk.joint_names
    swap = [names.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")) for n in names]
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    cases = [normalize_dirs(randn(3, N_POSES, sk.pose_dim, seed=k), sk) for k in range(2)]
    cases.append(torch.from_numpy(make_talk(0, "test", seconds=3.0, with_audio=False).dirs))
    for dirs in cases:
        before = dirs.clone()
        got = fn(dirs)
        if not torch.equal(dirs, before):
            raise AssertionError("expected the poses you were given to stay as they were; your function changed "
                                 "them (return a new tensor instead)")
        got = tensor(got, "the mirrored pose", shape=dirs.shape)
        want = dirs_to_joints(dirs.double(), sk)[..., swap, :] * flip     # x -> -x, left <-> right
        close(dirs_to_joints(got, sk), want, "joint positions of your mirrored pose (x negated, left and right "
              "swapped)", atol=1e-5)
        close(fn(got.to(dirs.dtype)), dirs, "your mirror applied twice", atol=1e-5)
    return "The mirrored skeleton is the original seen in a mirror, and mirroring twice gives it back."


@exercise("01.3", "Cut a talk into training windows", "cut the windows yourself",
          refuses=("data.SyntheticCoSpeech", "data.make_talk"))
def _check_01_3(fn):
    from ..data import SyntheticCoSpeech

    for seconds, stride in ((8.0, 10), (5.0, 7), (9.3, 30)):
        ds = SyntheticCoSpeech("test", n_talks=1, talk_seconds=seconds, stride=stride)
        talk = ds.talks[0]
        audio, poses = pair(fn(talk.dirs.copy(), talk.audio.copy(), ds.mean_dir.clone(), stride), "your windows")
        what = f"a {seconds} s talk ({len(talk.dirs)} frames) cut with stride {stride}"
        close(poses, ds.poses, f"pose windows of {what}", atol=1e-6)
        close(audio, ds.audio, f"audio windows of {what}", atol=1e-7)
    return "Your windows are SyntheticCoSpeech's, poses and audio, for any talk length and stride."
