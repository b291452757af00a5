"""FLOPs of a call (``torch.utils.flop_counter``) and the machine's matmul rate, the ceiling a
dense model's FLOP rate is compared with."""

from __future__ import annotations

from collections.abc import Callable

import torch

from .timing import stats, time_repeats

__all__ = ["count_flops", "matmul_gflops"]


def _sdpa_fwd(query, key, value, *args, out_shape=None, **kwargs) -> int:
    b, h, s_q, d = query
    s_k, d_v = key[-2], value[-1]
    return 2 * b * h * s_q * s_k * d + 2 * b * h * s_q * s_k * d_v      # q k^T, then (scores) v


def _sdpa_bwd(grad_out, query, key, value, *args, out_shape=None, **kwargs) -> int:
    b, h, s_q, d = query
    s_k, d_v = key[-2], value[-1]
    # recompute scores; grad wrt scores and v; grad wrt q and k: five matmuls
    return 2 * b * h * s_q * s_k * (d + d_v + d_v + d + d)


def _flop_mapping() -> dict:
    """FlopCounterMode has no formula for the CPU flash-attention kernels that timm's Block calls
    through scaled_dot_product_attention; count them as the two (forward) and five (backward)
    matmuls they are, like torch's formulas for the GPU kernels."""
    aten = torch.ops.aten
    mapping = {}
    for name, f in (("_scaled_dot_product_flash_attention_for_cpu", _sdpa_fwd),
                    ("_scaled_dot_product_flash_attention_for_cpu_backward", _sdpa_bwd)):
        if hasattr(aten, name):
            mapping[getattr(aten, name)] = f
    return mapping


def count_flops(fn: Callable[[], object]) -> dict:
    """FLOPs of one call of ``fn`` (matmuls, convolutions, attention), total and per operator."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False, custom_mapping=_flop_mapping()) as fc:
        fn()
    per_op = {str(k): int(v) for k, v in fc.get_flop_counts().get("Global", {}).items()}
    return {"total": int(fc.get_total_flops()), "per_op": per_op}


def matmul_gflops(n: int = 1024, repeats: int = 20) -> dict:
    """The machine's float32 matmul rate (n x n @ n x n, 2 n^3 FLOPs), median over repeats, at
    the current thread count: the ceiling a dense model's FLOP rate can be compared with."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(n, n, generator=g), torch.randn(n, n, generator=g)
    times = time_repeats(lambda: a @ b, repeats, warmup=3)
    s = stats(times)
    return {"n": n, "gflops": 2 * n ** 3 / s["median"] / 1e9, "seconds": s, "threads": torch.get_num_threads()}
