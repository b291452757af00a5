"""The authors' sampling loop, re-implemented from ``docs/paper.md`` (not copied), for timing it
beside :meth:`DiffGesture.sample` on the same weights.

What the authors' sampler does, and so what :func:`authors_sample` does, step by step:

* the context once: the seed-pose channel (the 4 known poses, zeros after, indicator 1) next to
  the audio feature of the Table 1 encoder; the unconditional context is the learned null
  embedding (1 x ctx_dim) repeated over the N frames;
* x_T ~ N(0, I) of shape (B, N, C), then for t = T..1:
* the stabilizer's noise z(t) as their code draws it: a full z ~ N(0, I) (B, N, C); for
  1 < t < t0 (t0 = 25) that z is discarded and the smooth-sampling noise is drawn frame by frame
  in Python (:func:`benchmarks.noise.authors_loop`: a shared ``z0 = sigma_a * randn(B, 1, C)``
  with ``sigma_a = (t - t0)^2 / t0^2``, then ``z_n = sqrt(1 - sigma_a^2) randn(B, 1, C) + z0``
  for every frame n); z = 0 at t = 1;
* classifier-free guidance in one batch: x_t and beta_t doubled, the conditional and the null
  context stacked, one forward of the denoiser, split in two and mixed as
  ``eps = eps_uncond + s (eps_cond - eps_uncond)`` (s = 1.15);
* the denoiser's forward composed as the authors' transformer is: per frame
  ``[x_t, beta_t, sin beta_t, cos beta_t, context]``, Linear + learned positional embedding, the
  first 4 timm Blocks, LayerNorm, the other 4, LayerNorm, the 2-layer head, run through the
  modules of the package's :class:`~diffgesture_lite.denoiser.GestureTransformer` (the same timm
  blocks and weights: what is compared is the loop around them);
* the reverse step with their coefficients, ``c0 = 1 / sqrt(alpha_t)``,
  ``c1 = (1 - alpha_t) / sqrt(1 - alphabar_t)``, ``x_{t-1} = c0 (x_t - c1 eps) + sigma_t z`` with
  ``sigma_t^2 = (1 - alphabar_{t-1}) / (1 - alphabar_t) beta_t`` read off the schedule's table
  (docs/paper.md gives the formula, not where it is computed; a table is the cheaper choice, so
  the authors' loop is not charged for work it may not do).

It runs under ``torch.no_grad`` like :meth:`DiffGesture.sample`, and draws every random number
from the ``generator`` it is given.

Same weights and the same noise give the same sample as ``DiffGesture.sample`` to float
tolerance; the same *generator* does not, because the two draw the noise of 1 < t < t0 in
different orders and shapes (a discarded full z, then 1 + N draws of (B, 1, C), against one
(B, 1, C) and one (B, N, C) draw; torch's CPU normal sampler also gives different numbers for one
(1, N, C) draw than for N draws of (1, 1, C)). :func:`replay` hands the noise the authors' loop
drew to ``DiffGesture.sample`` so that the two can be compared number for number; with
``t0 = 1`` (no per-frame region) the same generator gives the same draws as the ``naive``
strategy. The small difference that remains is float32 round-off: the authors' ``1 - alpha_t``
and ``1 - alphabar_t`` are taken in float32, where the package reads ``beta_t`` and
``sqrt(1 - alphabar_t)`` off buffers computed in float64.
"""

from __future__ import annotations

import torch

from diffgesture_lite import DiffGesture
from diffgesture_lite.stabilizer import AUTHORS_T0, Smooth

from .noise import authors_loop

__all__ = ["check_authors_model", "authors_denoise", "authors_noise", "authors_sample", "replay"]


def check_authors_model(model: DiffGesture) -> None:
    """The authors' sampler runs the paper's model only: say what else a model would need."""
    cfg = model.cfg
    wrong = {k: v for k, v in (("backbone", cfg.backbone), ("prediction", cfg.prediction),
                               ("time_embedding", cfg.time_embedding), ("context_code", cfg.context_code),
                               ("standardize", cfg.standardize))
             if v != {"backbone": "transformer", "prediction": "eps", "time_embedding": "beta",
                      "context_code": "100", "standardize": False}[k]}
    if wrong:
        raise ValueError("the authors' sampler needs the paper's model (backbone 'transformer', prediction "
                         "'eps', time_embedding 'beta', audio-only context '100', standardize False); "
                         f"this model has {wrong}")


def authors_denoise(net, x_t: torch.Tensor, beta: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
    """The authors' transformer forward on the modules of a GestureTransformer ``net``.

    x_t (B, N, C), beta (B,), context (B, N, ctx_dim) -> eps (B, N, C).
    """
    B, N, _ = x_t.shape
    beta = beta.view(B, 1, 1)                                                  # (B, 1, 1)
    time_emb = torch.cat([beta, torch.sin(beta), torch.cos(beta)], dim=-1)     # (B, 1, 3)
    h = torch.cat([x_t, time_emb.repeat(1, N, 1), context], dim=-1)            # (B, N, dim_input)
    h = net.embed(h) + net.pos_embed                                           # (B, N, hidden)
    for blk in net.blocks1:
        h = blk(h)
    h = net.norm1(h)
    for blk in net.blocks2:
        h = blk(h)
    h = net.norm2(h)
    return net.head(h)                                                         # (B, N, C)


def authors_noise(shape, t: int, t0: int = AUTHORS_T0, generator: torch.Generator | None = None) -> torch.Tensor:
    """z(t) (B, N, C) drawn as the authors' loop draws it (zeros at t = 1)."""
    if t <= 1:
        return torch.zeros(shape)
    if t < t0:                      # smooth sampling: a full z drawn and replaced, then the per-frame loop
        return authors_loop(shape, t, t0, generator=generator)
    return torch.randn(*shape, generator=generator)                            # (B, N, C)


@torch.no_grad()
def authors_sample(model: DiffGesture, seed_poses: torch.Tensor, audio: torch.Tensor, *,
                   guidance: float | None = None, t0: int = AUTHORS_T0, generator: torch.Generator | None = None,
                   x_T: torch.Tensor | None = None, record: dict | None = None) -> torch.Tensor:
    """A DDPM sample (B, N, C) the authors' way. seed_poses (B, n_pre, C), audio (B, 36267).

    ``guidance`` defaults to the model's (1.15); ``t0`` is the smooth-sampling threshold (the
    authors' 25; 1 switches the per-frame region off). ``x_T`` replaces the first draw. If
    ``record`` is a dict it receives ``x_T`` and ``z`` ({t: z(t)}), the noise this call used.
    """
    check_authors_model(model)
    cfg, sched, net = model.cfg, model.schedule, model.denoiser
    s = cfg.guidance if guidance is None else float(guidance)
    B, N, C = seed_poses.shape[0], cfg.n_poses, cfg.pose_dim
    was_training = model.training
    model.eval()
    try:
        pre_seq = model.seed_channel(seed_poses)                               # (B, N, C + 1)
        context = torch.cat([pre_seq, model.audio_encoder(audio)], dim=2)      # (B, N, ctx_dim)
        uncond = model.null_context.repeat(N, 1).unsqueeze(0).expand(B, N, -1)  # (B, N, ctx_dim)
        context_in = torch.cat([context, uncond], 0)                           # (2B, N, ctx_dim)
        x_t = torch.randn(B, N, C, generator=generator) if x_T is None else x_T
        if record is not None:
            record["x_T"], record["z"] = x_t.clone(), {}
        for t in range(sched.num_steps, 0, -1):
            z = authors_noise((B, N, C), t, t0, generator)
            if record is not None:
                record["z"][t] = z
            alpha, alpha_bar = sched.alphas[t], sched.alpha_bars[t]
            sigma = sched.sigmas[t]            # sqrt((1 - alphabar_{t-1}) / (1 - alphabar_t) beta_t), precomputed
            c0 = 1.0 / torch.sqrt(alpha)
            c1 = (1 - alpha) / torch.sqrt(1 - alpha_bar)
            beta = sched.betas[[t] * B]                                        # (B,)
            e = authors_denoise(net, torch.cat([x_t] * 2), torch.cat([beta] * 2), context_in)  # (2B, N, C)
            e_cond, e_uncond = e.chunk(2)
            eps = e_uncond + s * (e_cond - e_uncond)
            x_t = c0 * (x_t - c1 * eps) + sigma * z                            # x_{t-1}
        return x_t
    finally:
        model.train(was_training)


class _Replay(Smooth):
    """The noise one authors' run drew, handed back step by step through the strategy interface."""

    name = "replay"

    def __init__(self, z: dict, num_steps: int):
        super().__init__("quadratic", min(AUTHORS_T0, num_steps), num_steps)
        self.z = z

    def sample(self, shape, t, generator=None, device=None, dtype=torch.float32):
        z = self.z[t]
        if tuple(z.shape) != tuple(shape):
            raise ValueError(f"recorded noise at t={t} has shape {tuple(z.shape)}, the sampler asks for {tuple(shape)}")
        return z.to(device=device, dtype=dtype)


def replay(record: dict, num_steps: int) -> dict:
    """Keywords for :meth:`DiffGesture.sample` that reuse the noise of an :func:`authors_sample`
    call with ``record=``: ``x_T`` and a strategy that returns its z(t)."""
    if not isinstance(record, dict) or not {"x_T", "z"} <= set(record):
        raise ValueError("replay needs the record of an authors_sample call (keys 'x_T' and 'z')")
    return {"x_T": record["x_T"], "strategy": _Replay(record["z"], num_steps)}
