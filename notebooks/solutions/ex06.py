"""Worked solutions of notebook 06's exercises (the metrics)."""

import numpy as np
import torch

from diffgesture_lite.clip import FPS, N_POSES
from diffgesture_lite.data import train_mean_dir
from diffgesture_lite.skeleton import TED_GESTURE, normalize_dirs


def ex06_1(mu1, var1, mu2, var2):
    """FGD of N(mu1, diag(var1)) and N(mu2, diag(var2)).

    Diagonal matrices commute, so Tr(S1 + S2 - 2 (S1 S2)^(1/2)) = sum (sqrt(v1) - sqrt(v2))^2.
    """
    return float(((mu1 - mu2) ** 2).sum() + ((np.sqrt(var1) - np.sqrt(var2)) ** 2).sum())


def ex06_2(audio_beats, motion_beats, sigma=0.1):
    """BC over clips: the mean over all audio beats of exp(-d^2 / 2 sigma^2), d the distance to
    the nearest motion beat of the same clip; clips without motion (or audio) beats skipped."""
    total, n = 0.0, 0
    for a, m in zip(audio_beats, motion_beats):
        if len(a) == 0 or len(m) == 0:
            continue
        nearest = np.abs(np.asarray(a)[:, None] - np.asarray(m)[None, :]).min(1)   # (n_audio,)
        total += float(np.exp(-nearest ** 2 / (2 * sigma ** 2)).sum())
        n += len(a)
    return total / n


def ex06_3(onsets, amplitude=0.8, lead=0.45):
    """(34, 27) unit directions whose forearms swing between two elbow angles and stop on every
    onset: cosine ease from knot to knot, so the angle change has a dip exactly at each knot.

    Beats are frames whose incoming change (frame f-1 -> f) is smallest, so the knots sit half a
    frame before the onsets; two knots outside the onsets keep the arms moving into the first and
    out of the last onset (a dip needs motion on both sides), and no other dips appear.
    """
    rest = normalize_dirs(train_mean_dir(), TED_GESTURE).double().reshape(9, 3)   # (9, 3) the mean pose
    knots = np.concatenate([[onsets[0] - lead], onsets, [onsets[-1] + lead]]) - 0.5 / FPS
    values = amplitude * (np.arange(len(knots)) % 2)                 # 0, A, 0, A, ...
    t = np.arange(N_POSES) / FPS
    j = np.clip(np.searchsorted(knots, t) - 1, 0, len(knots) - 2)
    tau = np.clip((t - knots[j]) / (knots[j + 1] - knots[j]), 0, 1)
    theta = values[j] + (values[j + 1] - values[j]) * (1 - np.cos(np.pi * tau)) / 2   # (34,) radians
    out = rest[None].repeat(N_POSES, 1, 1)                           # (34, 9, 3)
    for upper, fore in ((4, 5), (7, 8)):                             # both elbows (bone indices)
        u, f = rest[upper], rest[fore]
        n = torch.linalg.cross(u, f)
        n = n / n.norm()
        sign = 1.0 if torch.dot(u, f) > 0 else -1.0                   # bend away from straight/folded
        th = torch.from_numpy(sign * theta)[:, None]
        # rotate the forearm in the plane of the arm: the elbow angle changes by exactly theta
        out[:, fore] = torch.cos(th) * f + torch.sin(th) * torch.linalg.cross(n.expand(N_POSES, 3), f.expand(N_POSES, 3))
    return out.reshape(N_POSES, 27).float()
