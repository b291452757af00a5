"""diffgesture_lite: DiffGesture (Zhu et al., CVPR 2023) rebuilt small enough for a laptop CPU."""

__version__ = "0.1.0"

from .config import ModelConfig, preset
from .context import SpeakerEncoder, TextEncoder
from .data import SyntheticCoSpeech
from .denoiser import ConvDenoiser, GestureTransformer, GRUDenoiser
from .diffusion import VarianceSchedule, ddim_sample, ddpm_sample, dpmpp_sample, p_sample, q_sample
from .encoder import WavEncoder
from .model import DiffGesture
from .sampling import SamplingConfig
from .skeleton import TED_EXPRESSIVE, TED_GESTURE, Skeleton, get_skeleton
from .stabilizer import (
    Constant,
    Naive,
    NoiseStrategy,
    Smooth,
    Thresholding,
    make_strategy,
    property1_check,
)

__all__ = [
    "ConvDenoiser", "Constant", "DiffGesture", "GestureTransformer", "GRUDenoiser", "ModelConfig",
    "Naive", "NoiseStrategy", "SamplingConfig", "Skeleton", "Smooth", "SpeakerEncoder", "SyntheticCoSpeech",
    "TED_EXPRESSIVE", "TED_GESTURE", "TextEncoder", "Thresholding", "VarianceSchedule", "WavEncoder",
    "ddim_sample", "ddpm_sample", "dpmpp_sample", "get_skeleton", "make_strategy", "p_sample", "preset",
    "property1_check", "q_sample",
]
