"""Worked solutions of notebook 03's exercises (the denoiser's input and attention)."""

import math

import torch


def ex03_1(seed_poses, n_poses):
    """(B, n_pre, C) seed poses -> (B, n_poses, C + 1): poses in the first frames, indicator 1 there."""
    B, n_pre, C = seed_poses.shape
    ch = seed_poses.new_zeros(B, n_poses, C + 1)
    ch[:, :n_pre, :C] = seed_poses
    ch[:, :n_pre, C] = 1.0                              # the indicator: "this pose is given"
    return ch


def ex03_2(t, dim, max_period=10000.0):
    """[sin(t w_k), cos(t w_k)], w_k = max_period^(-k / (dim/2)): (B,) -> (B, dim)."""
    half = dim // 2
    w = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)   # (half,)
    args = t.float()[:, None] * w[None]                                                  # (B, half)
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


def ex03_3(attn, x):
    """timm's multi-head self-attention written out: (B, N, H) -> (B, N, H)."""
    B, N, H = x.shape
    h = attn.num_heads
    d = H // h                                                        # channels per head
    qkv = attn.qkv(x).reshape(B, N, 3, h, d).permute(2, 0, 3, 1, 4)   # (3, B, heads, N, d)
    q, k, v = qkv[0], qkv[1], qkv[2]
    weights = (q @ k.transpose(-2, -1) / math.sqrt(d)).softmax(dim=-1)   # (B, heads, N, N), rows sum to 1
    out = (weights @ v).transpose(1, 2).reshape(B, N, H)              # heads side by side again
    return attn.proj(out)
