"""Model configuration: one dataclass and named presets.

``ted_gesture`` and ``ted_expressive`` are the paper's models (Section B of the supplementary and
the authors' code); ``tiny`` is the CPU-sized model the notebooks train. Every field has the
paper's value unless a preset says otherwise.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

from .clip import N_POSES, N_PRE_POSES

__all__ = ["ModelConfig", "preset", "PRESETS", "BACKBONES", "PREDICTIONS", "TIME_EMBEDDINGS", "COURSE_RECIPE"]

BACKBONES = ("transformer", "gru", "conv")
PREDICTIONS = ("eps", "x0", "v")
TIME_EMBEDDINGS = ("beta", "sinusoidal")


def context_flags(code: str) -> dict[str, bool]:
    """The inverse of :attr:`ModelConfig.context_code`: Table 2's three 0/1 digits (audio, text,
    speaker) as ``ModelConfig`` fields, e.g. ``"101"`` -> ``use_audio=True, use_text=False,
    use_speaker=True``."""
    if not isinstance(code, str) or len(code) != 3 or set(code) - {"0", "1"}:
        raise ValueError(f"a context code is three 0/1 digits (audio, text, speaker), e.g. '100', got {code!r}")
    return {"use_audio": code[0] == "1", "use_text": code[1] == "1", "use_speaker": code[2] == "1"}


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to build a :class:`~diffgesture_lite.model.DiffGesture`.

    Per-frame denoiser input (Section B): ``[x_t, beta_t, sin beta_t, cos beta_t, context]`` with
    ``context = [seed poses (pose_dim), indicator (1), audio (32), text, speaker]``, so with audio
    only ``dim_input = 2 * pose_dim + 3 + 1 + 32`` (90 for TED Gesture, 288 for TED Expressive).
    """

    name: str = "custom"
    skeleton: str = "ted_gesture"
    pose_dim: int = 27
    n_poses: int = N_POSES         # the paper's clip (clip.py): 34 frames,
    n_pre_poses: int = N_PRE_POSES  # 4 of them seed poses
    # context (Section C.1): any of the 8 audio / text / speaker combinations
    use_audio: bool = True
    use_text: bool = False
    use_speaker: bool = False
    audio_dim: int = 32          # Table 1 output channels
    text_dim: int = 32
    vocab_size: int = 40
    speaker_dim: int = 16
    n_speakers: int = 8
    # denoiser (Section B, Table 3)
    backbone: str = "transformer"
    hidden: int = 256
    depth: int = 8               # transformer blocks, arranged as two equal groups
    heads: int = 8
    mlp_ratio: float = 4.0
    head_negative_slope: float = 0.01  # authors' code: LeakyReLU(True) -> slope 1.0 (linear head)
    gru_layers: int = 4
    # diffusion (DDPM) and classifier-free guidance
    diffusion_steps: int = 500
    beta_1: float = 1e-4
    beta_T: float = 0.02
    null_cond_prob: float = 0.1
    guidance: float = 1.15
    # training recipe of the denoiser. The paper's values are the defaults; the ``tiny`` preset
    # departs from them (see :func:`preset` and notebook 09 for what each change measures)
    prediction: str = "eps"        # "eps" (the paper: the noise), "x0" (the clean clip) or "v" (their mix)
    time_embedding: str = "beta"   # "beta": [beta_t, sin, cos] (the paper); "sinusoidal": MLP(sin/cos of t)
    time_dim: int = 32             # width of the "sinusoidal" embedding fed to every frame
    standardize: bool = False      # scale every pose dimension to unit variance (the paper: mean only)
    velocity_loss: float = 0.0     # weight of || d/dt x0_hat - d/dt x0 ||^2 (frame differences)
    acceleration_loss: float = 0.0  # weight of the same on second differences

    def __post_init__(self):
        if self.backbone not in BACKBONES:
            raise ValueError(f"backbone must be one of {BACKBONES}, got {self.backbone!r}")
        for f in ("pose_dim", "n_poses", "hidden", "depth", "heads", "diffusion_steps", "gru_layers"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be >= 1, got {getattr(self, f)}")
        if not 0 <= self.n_pre_poses < self.n_poses:
            raise ValueError(f"n_pre_poses must be in [0, n_poses), got {self.n_pre_poses}")
        if self.backbone == "transformer" and (self.depth % 2 or self.hidden % self.heads):
            raise ValueError("transformer: depth must be even (two groups) and hidden divisible by heads, "
                             f"got depth={self.depth}, hidden={self.hidden}, heads={self.heads}")
        if not 0 < self.beta_1 < self.beta_T < 1:
            raise ValueError(f"need 0 < beta_1 < beta_T < 1, got {self.beta_1}, {self.beta_T}")
        if not 0 <= self.null_cond_prob < 1:
            raise ValueError(f"null_cond_prob must be in [0, 1), got {self.null_cond_prob}")
        if not math.isfinite(self.guidance) or self.guidance < 0:
            raise ValueError(f"guidance must be a finite number >= 0, got {self.guidance}")
        if self.prediction not in PREDICTIONS:
            raise ValueError(f"prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if self.time_embedding not in TIME_EMBEDDINGS:
            raise ValueError(f"time_embedding must be one of {TIME_EMBEDDINGS}, got {self.time_embedding!r}")
        if self.time_dim < 1:
            raise ValueError(f"time_dim must be >= 1, got {self.time_dim}")
        for f in ("velocity_loss", "acceleration_loss"):
            v = getattr(self, f)
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{f} must be a finite weight >= 0, got {v}")

    @property
    def context_dim(self) -> int:
        """Seed poses + indicator + the enabled context features, per frame."""
        return (self.pose_dim + 1 + self.audio_dim * self.use_audio + self.text_dim * self.use_text
                + self.speaker_dim * self.use_speaker)

    @property
    def time_width(self) -> int:
        """Channels of the time input per frame: 3 for the paper's [beta, sin, cos], else time_dim."""
        return 3 if self.time_embedding == "beta" else self.time_dim

    @property
    def dim_input(self) -> int:
        """x_t + time embedding (3 in the paper) + context, per frame."""
        return self.pose_dim + self.time_width + self.context_dim

    @property
    def context_code(self) -> str:
        """Table 2's logits: audio, text, speaker as three 0/1 digits (``"100"`` is the paper's)."""
        return f"{int(self.use_audio)}{int(self.use_text)}{int(self.use_speaker)}"

    def replace(self, **changes) -> ModelConfig:
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown ModelConfig fields {sorted(unknown)}")
        return cls(**d)

    def to_json(self, path: str | Path | None = None) -> str:
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            Path(path).write_text(text)
        return text

    @classmethod
    def from_json(cls, text_or_path: str | Path) -> ModelConfig:
        p = Path(text_or_path)
        text = p.read_text() if not str(text_or_path).lstrip().startswith("{") else str(text_or_path)
        return cls.from_dict(json.loads(text))


# The course's recipe for the tiny model: the departures from the paper's training recipe that
# make a 0.3 M-parameter model trained for minutes on a CPU smooth and audio-driven. Each one is
# a ModelConfig field (so a checkpoint records it) and is measured alone and together in
# notebook 09 and benchmarks/results/recipe.json.
COURSE_RECIPE: dict = dict(
    prediction="x0",             # predict the clean clip: no 1/sqrt(alphabar) amplification of errors
    time_embedding="sinusoidal",  # beta_t spans only 1e-4..1e-3 for t <= 25, t itself does not
    standardize=True,            # unit variance per dimension: the small bones' motion is not lost in noise
    velocity_loss=1.0,           # temporal differences of x0_hat against the ground truth's:
    acceleration_loss=1.0,       # first and second, so that high-frequency errors (jerk) cost most
)

_TINY = dict(name="tiny", skeleton="ted_gesture", pose_dim=27, hidden=64, depth=4, heads=4)

PRESETS: dict[str, ModelConfig] = {
    # TED Gesture: 27-D poses, hidden 256 -> 6,457,271 parameters
    "ted_gesture": ModelConfig(name="ted_gesture", skeleton="ted_gesture", pose_dim=27, hidden=256),
    # TED Expressive: 126-D poses, hidden 512 -> 25,620,093 parameters
    "ted_expressive": ModelConfig(name="ted_expressive", skeleton="ted_expressive", pose_dim=126,
                                  hidden=512),
    # tiny: see preset() for how and why it departs from the paper
    "tiny": ModelConfig(**_TINY, **COURSE_RECIPE),
    # the tiny network trained with the paper's recipe, for the comparison of notebook 09
    "tiny_paper": ModelConfig(**(_TINY | {"name": "tiny_paper"})),
}


def preset(name: str, **overrides) -> ModelConfig:
    """A named configuration: ``"ted_gesture"``, ``"ted_expressive"``, ``"tiny"`` or ``"tiny_paper"``.

    ``tiny`` departs from the paper's network in exactly these ways, all to train on a laptop CPU
    in minutes:

    * hidden size 64 instead of 256 (attention and MLP cost fall ~16x);
    * 4 transformer blocks (2 + 2) instead of 8 (4 + 4);
    * 4 attention heads instead of 8 (16 channels per head against the paper's 32);

    and from the paper's training recipe by :data:`COURSE_RECIPE` (x0-prediction, a sinusoidal
    embedding of t, per-dimension standardisation, a velocity loss). ``tiny_paper`` is the same
    network with the paper's recipe. Everything else is the paper's: the Table 1 audio encoder
    unchanged, 27-D TED Gesture poses, 34 frames with 4 seed poses, 500 diffusion steps with linear
    betas 1e-4..0.02, null-context probability 0.1 and guidance 1.15. Keyword ``overrides``
    replace fields (e.g. ``backbone="gru"``).
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return PRESETS[name].replace(**overrides) if overrides else PRESETS[name]
