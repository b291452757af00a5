"""Training DiffGesture on the synthetic talks, on a CPU.

The authors' optimiser: Adam, lr 5e-4, betas (0.5, 0.999), gradient-norm clip 10, constant lr
(batch 128 and 500 epochs on TED; here a step count and/or a time budget, batch 32 by default).
Batches are drawn from the stacked tensors of :class:`~diffgesture_lite.data.SyntheticCoSpeech`
(or any dataset with ``batch(index)``, ``__len__``, ``skeleton``, ``poses`` and ``mean_dir``: the
way in for real TED data), with an explicit seed, so a run repeats on the same machine and torch
version. The model trains where it is: move it to a GPU first (``model.to("cuda")``) and batches
follow it.

The course's recipe for the tiny model (:data:`RECIPES`) adds, beyond the paper, each switchable:

* ``warmup_steps`` of linear lr warm-up, then a cosine decay to ``final_lr_ratio`` x lr;
* ``ema_decay``: an exponential moving average of the weights (and buffers) for sampling, with
  the warm-up ``decay_k = min(ema_decay, (1 + k) / (10 + k))`` so that a short run is not
  dominated by its first, untrained weights;
* ``t_per_clip`` noise levels per clip (see :meth:`DiffGesture.loss`);
* ``augment``: :class:`~diffgesture_lite.augment.AudioAugment` on every batch's audio.
"""

from __future__ import annotations

import math
import time

import torch

from .augment import AudioAugment
from .data import SyntheticCoSpeech
from .model import DiffGesture

__all__ = ["train", "validation_loss", "make_optimizer", "lr_factor", "RECIPES"]

# training settings of the two recipes (the model-side half lives in config.COURSE_RECIPE)
RECIPES: dict[str, dict] = {
    "paper": dict(warmup_steps=0, final_lr_ratio=1.0, ema_decay=0.0, t_per_clip=1, augment=False),
    "course": dict(warmup_steps=200, final_lr_ratio=0.05, ema_decay=0.0, t_per_clip=4, augment=True),
}


def make_optimizer(model: DiffGesture, lr: float = 5e-4) -> torch.optim.Adam:
    """Adam(lr 5e-4, betas (0.5, 0.999)), as the authors train."""
    return torch.optim.Adam(model.parameters(), lr=lr, betas=(0.5, 0.999))


def lr_factor(step: int, steps: int, warmup_steps: int = 0, final_lr_ratio: float = 1.0) -> float:
    """Multiplier of the base lr at ``step`` (0-based): linear warm-up, then cosine to the ratio."""
    if warmup_steps and step < warmup_steps:
        return (step + 1) / warmup_steps
    if final_lr_ratio == 1.0:
        return 1.0
    span = max(1, steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / span)
    return final_lr_ratio + (1 - final_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


@torch.no_grad()
def validation_loss(model: DiffGesture, ds: SyntheticCoSpeech, n: int = 256, seed: int = 1234,
                    batch_size: int = 128) -> float:
    """The training objective on the first ``n`` windows of ``ds`` with fixed t and noise draws."""
    was = model.training
    model.eval()
    device = model.null_context.device
    g = torch.Generator(device=device).manual_seed(seed)
    idx = torch.arange(min(n, len(ds)))
    total = 0.0
    for i in range(0, len(idx), batch_size):
        b = idx[i:i + batch_size]
        batch = {k: v.to(device) for k, v in ds.batch(b).items()}
        total += model.loss(batch, generator=g).item() * len(b)
    model.train(was)
    return total / len(idx)


class _EMA:
    """Exponential moving average of a model's floating-point parameters and buffers."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}
        self.updates = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))  # warm-up of the decay
        for k, v in model.state_dict().items():
            if v.dtype.is_floating_point:
                self.shadow[k].mul_(d).add_(v.detach(), alpha=1 - d)
            else:
                self.shadow[k].copy_(v)

    def copy_to(self, model: torch.nn.Module) -> None:
        model.load_state_dict(self.shadow)


def train(model: DiffGesture, train_ds: SyntheticCoSpeech, val_ds: SyntheticCoSpeech | None = None,
          steps: int = 1000, max_seconds: float | None = None, batch_size: int = 32, lr: float = 5e-4,
          grad_clip: float = 10.0, seed: int = 0, val_every: int = 200, progress: bool = True,
          optimizer: torch.optim.Optimizer | None = None, warmup_steps: int = 0,
          final_lr_ratio: float = 1.0, ema_decay: float = 0.0, t_per_clip: int = 1,
          augment: bool | AudioAugment = False) -> dict:
    """Train for ``steps`` steps or ``max_seconds`` seconds, whichever ends first.

    The defaults are the paper's recipe; ``**RECIPES["course"]`` gives the course's. The model's
    pose statistics (mean, and the scale if ``cfg.standardize``) are set from ``train_ds``. With
    ``ema_decay`` the model ends holding the averaged weights. Returns the history: ``step``,
    ``loss`` (every step), ``lr``, ``val_step``/``val_loss`` (every ``val_every`` steps and at the
    end, of the live weights), ``seconds``, ``steps_per_second``.
    """
    from tqdm.auto import tqdm

    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if max_seconds is not None and max_seconds <= 0:
        raise ValueError(f"max_seconds must be > 0, got {max_seconds}")
    if batch_size < 1 or batch_size > len(train_ds):
        raise ValueError(f"batch_size must be in 1..{len(train_ds)} (the training windows), got {batch_size}")
    if model.cfg.pose_dim != train_ds.skeleton.pose_dim:
        raise ValueError(f"model pose_dim {model.cfg.pose_dim} does not match the data's {train_ds.skeleton.pose_dim}")
    if warmup_steps < 0 or not 0 < final_lr_ratio <= 1:
        raise ValueError(f"need warmup_steps >= 0 and 0 < final_lr_ratio <= 1, got {warmup_steps}, {final_lr_ratio}")
    if not 0 <= ema_decay < 1:
        raise ValueError(f"ema_decay must be in [0, 1), got {ema_decay}")
    device = model.null_context.device  # CUDA only if the caller moved the model there
    g = torch.Generator().manual_seed(seed)  # batch order, and on a CPU also t, noise and null-context draws
    g_dev = g if device.type == "cpu" else torch.Generator(device=device).manual_seed(seed + 1)
    aug = AudioAugment() if augment is True else (augment or None)
    opt = optimizer or make_optimizer(model, lr)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: lr_factor(k, steps, warmup_steps, final_lr_ratio))
    model.set_pose_statistics(train_ds.mean_dir, train_ds.poses)
    model.to(device)
    ema = _EMA(model, ema_decay) if ema_decay > 0 else None
    hist = {"step": [], "loss": [], "lr": [], "val_step": [], "val_loss": [], "grad_norm": []}
    model.train()
    t_start = time.perf_counter()
    perm, pos = torch.randperm(len(train_ds), generator=g), 0
    bar = tqdm(total=steps, disable=not progress, desc="train", leave=True)
    step = 0
    for step in range(1, steps + 1):
        if pos + batch_size > len(perm):  # a new epoch
            perm, pos = torch.randperm(len(train_ds), generator=g), 0
        idx = perm[pos:pos + batch_size]
        pos += batch_size
        batch = {k: v.to(device) for k, v in train_ds.batch(idx).items()}
        if aug is not None and "audio" in batch:
            batch["audio"] = aug(batch["audio"], generator=g_dev)
        loss = model.loss(batch, generator=g_dev, t_per_clip=t_per_clip)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gn = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        hist["lr"].append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
        if ema is not None:
            ema.update(model)
        hist["step"].append(step)
        hist["loss"].append(loss.item())
        hist["grad_norm"].append(float(gn))
        bar.update(1)
        if step % 20 == 0:
            bar.set_postfix(loss=f"{sum(hist['loss'][-20:]) / 20:.4f}")
        if val_ds is not None and val_every and step % val_every == 0:
            hist["val_step"].append(step)
            hist["val_loss"].append(validation_loss(model, val_ds))
        if max_seconds is not None and time.perf_counter() - t_start > max_seconds:
            break
    bar.close()
    if val_ds is not None and (not hist["val_step"] or hist["val_step"][-1] != step):
        hist["val_step"].append(step)
        hist["val_loss"].append(validation_loss(model, val_ds))
    if ema is not None:
        ema.copy_to(model)
    hist["seconds"] = time.perf_counter() - t_start
    hist["steps_per_second"] = step / hist["seconds"]
    model.eval()
    return hist
