"""Training DiffGesture on the synthetic talks, on a CPU.

The authors' optimiser: Adam, lr 5e-4, betas (0.5, 0.999), gradient-norm clip 10 (batch 128 and
500 epochs on TED; here a step count and/or a time budget, batch 32 by default). Batches are
drawn from the stacked tensors of :class:`~diffgesture_lite.data.SyntheticCoSpeech` (or any
dataset with ``batch(index)``, ``__len__``, ``skeleton`` and ``mean_dir``: the way in for real TED
data), with an explicit seed, so a run repeats on the same machine and torch version. The model
trains where it is: move it to a GPU first (``model.to("cuda")``) and batches follow it.
"""

from __future__ import annotations

import time

import torch

from .data import SyntheticCoSpeech
from .model import DiffGesture

__all__ = ["train", "validation_loss", "make_optimizer"]


def make_optimizer(model: DiffGesture, lr: float = 5e-4) -> torch.optim.Adam:
    """Adam(lr 5e-4, betas (0.5, 0.999)), as the authors train."""
    return torch.optim.Adam(model.parameters(), lr=lr, betas=(0.5, 0.999))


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


def train(model: DiffGesture, train_ds: SyntheticCoSpeech, val_ds: SyntheticCoSpeech | None = None,
          steps: int = 1000, max_seconds: float | None = None, batch_size: int = 32, lr: float = 5e-4,
          grad_clip: float = 10.0, seed: int = 0, val_every: int = 200, progress: bool = True,
          optimizer: torch.optim.Optimizer | None = None) -> dict:
    """Train for ``steps`` steps or ``max_seconds`` seconds, whichever ends first.

    Returns the history: ``step``, ``loss`` (every step), ``val_step``/``val_loss`` (every
    ``val_every`` steps and at the end), ``seconds``, ``steps_per_second``.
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
    device = model.null_context.device  # CUDA only if the caller moved the model there
    g = torch.Generator().manual_seed(seed)  # batch order, and on a CPU also t, noise and null-context draws
    g_dev = g if device.type == "cpu" else torch.Generator(device=device).manual_seed(seed + 1)
    opt = optimizer or make_optimizer(model, lr)
    model.mean_dir = train_ds.mean_dir.clone()
    hist = {"step": [], "loss": [], "val_step": [], "val_loss": [], "grad_norm": []}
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
        loss = model.loss(batch, generator=g_dev)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gn = torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        opt.step()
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
    hist["seconds"] = time.perf_counter() - t_start
    hist["steps_per_second"] = step / hist["seconds"]
    model.eval()
    return hist
