"""DiffGesture: encoders + denoiser + variance schedule, with classifier-free guidance.

Context per frame (Section B): ``[seed poses (C), indicator (1), audio (32), text, speaker]``.
The first ``n_pre_poses`` frames carry the known seed poses with indicator 1; the others are
zero. In training, a learned null embedding (1 x ctx_dim) replaces the whole context of a clip
with probability ``null_cond_prob`` (0.1). Sampling runs conditional and unconditional in one
batched forward and mixes them: ``eps = eps_uncond + s (eps_cond - eps_uncond)`` (s = 1.15).
How to sample (sampler, stabilizer strategy, guidance, ...) is a
:class:`~diffgesture_lite.sampling.SamplingConfig`.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from .config import ModelConfig
from .context import SpeakerEncoder, TextEncoder
from .denoiser import build_denoiser
from .diffusion import VarianceSchedule, ddim_sample, ddpm_sample, q_sample
from .encoder import WavEncoder
from .sampling import SAMPLERS, SamplingConfig, check_guidance

__all__ = ["DiffGesture", "SAMPLERS"]  # SAMPLERS: re-exported from .sampling


class DiffGesture(nn.Module):
    """The whole model of the paper. ``loss(batch)`` for training, ``sample(batch)`` for inference."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.audio_encoder = WavEncoder() if cfg.use_audio else None
        self.text_encoder = TextEncoder(cfg.vocab_size, cfg.text_dim) if cfg.use_text else None
        self.speaker_encoder = SpeakerEncoder(cfg.n_speakers, cfg.speaker_dim) if cfg.use_speaker else None
        self.denoiser = build_denoiser(cfg)
        self.null_context = nn.Parameter(torch.randn(1, cfg.context_dim) * 0.02)  # (1, ctx_dim)
        self.schedule = VarianceSchedule(cfg.diffusion_steps, cfg.beta_1, cfg.beta_T)

    # ------------------------------------------------------------------------------------------
    # context
    # ------------------------------------------------------------------------------------------

    def seed_channel(self, seed_poses: torch.Tensor) -> torch.Tensor:
        """(B, n_pre, C) known poses -> (B, N, C + 1): poses copied in, zeros after, indicator."""
        cfg = self.cfg
        if seed_poses.ndim != 3 or seed_poses.shape[1:] != (cfg.n_pre_poses, cfg.pose_dim):
            raise ValueError(f"seed_poses must have shape (B, {cfg.n_pre_poses}, {cfg.pose_dim}), "
                             f"got {tuple(seed_poses.shape)}")
        B = seed_poses.shape[0]
        ch = seed_poses.new_zeros(B, cfg.n_poses, cfg.pose_dim + 1)  # (B, N, C + 1)
        ch[:, : cfg.n_pre_poses, : cfg.pose_dim] = seed_poses
        ch[:, : cfg.n_pre_poses, cfg.pose_dim] = 1.0                  # indicator logit
        return ch

    def context(self, seed_poses, audio=None, words=None, speaker=None) -> torch.Tensor:
        """Per-frame context (B, N, ctx_dim) from the seed poses and the enabled modalities."""
        cfg = self.cfg
        parts = [self.seed_channel(seed_poses)]
        B = seed_poses.shape[0]
        for used, value, what in ((cfg.use_audio, audio, "audio"), (cfg.use_text, words, "words"),
                                  (cfg.use_speaker, speaker, "speaker")):
            if used and value is None:
                raise ValueError(f"this model ({cfg.context_code}: audio/text/speaker) needs {what}")
            if used and value.shape[0] != B:
                raise ValueError(f"{what} has batch size {value.shape[0]}, seed_poses has {B}")
        if cfg.use_audio:
            parts.append(self.audio_encoder(audio))                     # (B, N, 32)
        if cfg.use_text:
            parts.append(self.text_encoder(words))                      # (B, N, text_dim)
        if cfg.use_speaker:
            parts.append(self.speaker_encoder(speaker, cfg.n_poses))    # (B, N, speaker_dim)
        return torch.cat(parts, dim=-1)

    def null(self, batch_size: int) -> torch.Tensor:
        """The learned null context broadcast to (B, N, ctx_dim)."""
        return self.null_context[None].expand(batch_size, self.cfg.n_poses, -1)

    def eps(self, x_t: torch.Tensor, t: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """eps_theta(x_t, t, c): the denoiser sees beta_t. t: (B,) long."""
        return self.denoiser(x_t, self.schedule.betas[t], context)

    # ------------------------------------------------------------------------------------------
    # training
    # ------------------------------------------------------------------------------------------

    def loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """Epsilon-prediction MSE with t ~ U{1..T} and null-context dropout.

        batch: ``poses`` (B, N, C) mean-subtracted directions, and ``audio`` (B, 36267),
        ``words`` (B, N), ``speaker`` (B,) as the config needs.
        """
        cfg = self.cfg
        x0 = batch["poses"]
        if x0.ndim != 3 or x0.shape[1:] != (cfg.n_poses, cfg.pose_dim):
            raise ValueError(f"batch['poses'] must be (B, {cfg.n_poses}, {cfg.pose_dim}), got {tuple(x0.shape)}")
        B, dev = x0.shape[0], x0.device
        ctx = self.context(x0[:, : cfg.n_pre_poses], batch.get("audio"), batch.get("words"), batch.get("speaker"))
        drop = torch.rand(B, generator=generator, device=dev) < cfg.null_cond_prob       # (B,)
        ctx = torch.where(drop[:, None, None], self.null(B).to(ctx.dtype), ctx)           # classifier-free
        t = self.schedule.uniform_sample_t(B, generator=generator, device=dev)          # (B,)
        noise = torch.randn(x0.shape, generator=generator, device=dev)                  # eps ~ N(0, I)
        x_t = q_sample(self.schedule, x0, t, noise)
        return F.mse_loss(self.eps(x_t, t, ctx), noise)

    # ------------------------------------------------------------------------------------------
    # sampling
    # ------------------------------------------------------------------------------------------

    def guided_eps_fn(self, context: torch.Tensor, guidance: float):
        """eps(x, t) with classifier-free guidance, conditional and unconditional in one batch."""
        guidance = check_guidance(guidance)
        B = context.shape[0]
        null = self.null(B).to(context.dtype)
        both = torch.cat([context, null], 0)  # (2B, N, ctx_dim), built once
        betas = self.schedule.betas

        def eps_fn(x: torch.Tensor, t: int) -> torch.Tensor:
            if guidance == 1.0:
                return self.denoiser(x, betas[t].expand(B), context)
            if guidance == 0.0:
                return self.denoiser(x, betas[t].expand(B), null)
            e = self.denoiser(torch.cat([x, x], 0), betas[t].expand(2 * B), both)  # (2B, N, C)
            e_cond, e_uncond = e[:B], e[B:]
            return e_uncond + guidance * (e_cond - e_uncond)

        return eps_fn

    def batch_context(self, batch: Mapping) -> torch.Tensor:
        """Per-frame context (B, N, ctx_dim) of a batch dict, the kind :meth:`loss` takes.

        ``poses`` (B, n_pre..N, C): its first ``n_pre_poses`` frames are the seed poses; ``audio``
        (B, 36267), ``words`` (B, N) and ``speaker`` (B,) as the config needs them (the
        modalities the config does not use are ignored, so a call site can pass them all).
        """
        if not isinstance(batch, Mapping) or "poses" not in batch:
            raise ValueError("a batch is a dict with 'poses' (B, n_pre..N, C) and the context "
                             f"modalities ('audio', 'words', 'speaker'), got {type(batch).__name__}")
        seed_poses = batch["poses"][:, : self.cfg.n_pre_poses]
        return self.context(seed_poses, batch.get("audio"), batch.get("words"), batch.get("speaker"))

    def resolve_sampling(self, sampling: SamplingConfig | None = None, **overrides) -> SamplingConfig:
        """``sampling`` with ``overrides``, validated for this model (t0 and DDIM steps within its
        T, ``None`` guidance = the config's scale); see :class:`~diffgesture_lite.sampling.SamplingConfig`."""
        return SamplingConfig.build(sampling, **overrides).resolve(self.schedule.num_steps, self.cfg.guidance)

    @torch.no_grad()
    def sample(self, seed_poses: torch.Tensor | None = None, audio=None, words=None, speaker=None, *,
               batch: Mapping | None = None, sampling: SamplingConfig | None = None, generator: torch.Generator | None = None,
               x_T: torch.Tensor | None = None, unconditional: bool = False, return_trajectory: bool = False,
               **overrides):
        """Generate (B, N, C) mean-subtracted direction vectors.

        The context is either ``seed_poses`` (B, n_pre, C) with ``audio`` (B, 36267), ``words``
        (B, N), ``speaker`` (B,) as the config needs, or ``batch``, a dict as :meth:`loss` takes
        it (``poses`` whose first ``n_pre_poses`` frames seed the clip, and the modalities).

        How to sample is a :class:`~diffgesture_lite.sampling.SamplingConfig` (``sampling``, whose
        fields may also be given as keywords: ``strategy``, ``ramp``, ``t0``, ``guidance``,
        ``sampler``, ``ddim_steps``, ``eta``, ``seed``). The defaults are the paper's sampler, the
        same for this method, the command line and the explorer: DDPM over all T steps, smooth
        sampling (the authors' quadratic ramp, t0 = min(25, T)), the config's guidance (1.15).
        ``generator`` overrides ``seed``. ``unconditional`` samples from the null context alone
        (a control). The model runs in eval mode during sampling. With ``return_trajectory``
        returns ``(x_0, trajectory)`` as :func:`~diffgesture_lite.diffusion.ddpm_sample` does.
        """
        if batch is None:
            if seed_poses is None:
                raise ValueError("sample needs seed_poses (B, n_pre, C) (with the modalities) or batch=")
            batch = {"poses": seed_poses, "audio": audio, "words": words, "speaker": speaker}
        elif any(v is not None for v in (seed_poses, audio, words, speaker)):
            raise ValueError("give the context either as batch= or as seed_poses with audio/words/speaker, "
                             "not both")
        s = self.resolve_sampling(sampling, **overrides)
        T = self.schedule.num_steps
        was_training = self.training
        self.eval()
        try:
            ctx = self.batch_context(batch)
            eps_fn = self.guided_eps_fn(ctx, 0.0 if unconditional else s.guidance)
            shape = (ctx.shape[0], self.cfg.n_poses, self.cfg.pose_dim)
            device = ctx.device
            kw = dict(strategy=s.make_strategy(T), generator=generator if generator is not None else
                      s.generator(device), device=device, x_T=x_T, return_trajectory=return_trajectory)
            if s.sampler == "ddpm":
                return ddpm_sample(eps_fn, self.schedule, shape, **kw)
            return ddim_sample(eps_fn, self.schedule, shape, steps=s.ddim_steps, eta=s.eta, **kw)
        finally:
            self.train(was_training)

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
