"""Worked solutions of notebook 01's exercises (data and skeleton).

Each function is named after its exercise id; check one with
``diffgesture_lite.course.check("01.1", ex01_1)``.
"""

import torch

from diffgesture_lite.clip import AUDIO_LEN, FPS, N_POSES, SR
from diffgesture_lite.skeleton import TED_GESTURE


def ex01_1(joints, sk):
    """Bone directions from joint positions: (..., n_joints, 3) -> (..., 3 n_bones)."""
    parents = [p for p, _, _ in sk.bones]
    children = [c for _, c, _ in sk.bones]
    v = joints[..., children, :] - joints[..., parents, :]          # (..., n_bones, 3) bone vectors
    v = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-8)            # unit length (a zero bone stays 0)
    return v.reshape(*v.shape[:-2], 3 * sk.n_bones)


def _mirror_joint(sk, j):
    name = sk.joint_names[j]
    if name.startswith("left_"):
        name = "right_" + name[len("left_"):]
    elif name.startswith("right_"):
        name = "left_" + name[len("right_"):]
    return sk.joint_names.index(name)


# bone b of the mirrored pose is the mirror image of bone MIRROR_BONE[b] of the original
MIRROR_BONE = [TED_GESTURE.bone_index(_mirror_joint(TED_GESTURE, p), _mirror_joint(TED_GESTURE, c))
               for p, c, _ in TED_GESTURE.bones]


def ex01_2(dirs):
    """Mirror TED Gesture poses left to right: (..., 27) -> (..., 27), a new tensor."""
    v = dirs.reshape(*dirs.shape[:-1], TED_GESTURE.n_bones, 3)       # (..., 9, 3)
    v = v[..., MIRROR_BONE, :] * torch.tensor([-1.0, 1.0, 1.0], dtype=dirs.dtype)   # swap arms, x -> -x
    return v.reshape(dirs.shape)


def ex01_3(dirs, audio, mean_dir, stride):
    """A talk's (T, C) directions and (S,) audio -> (W, 36267) audio windows, (W, 34, C) poses."""
    starts = range(0, len(dirs) - N_POSES + 1, stride)
    poses = torch.stack([torch.from_numpy(dirs[s:s + N_POSES]) for s in starts]) - mean_dir   # mean-subtracted
    a0 = [round(s * SR / FPS) for s in starts]                      # frame s starts at sample s * 16000 / 15
    clips = torch.stack([torch.from_numpy(audio[a:a + AUDIO_LEN]) for a in a0])
    return clips, poses
