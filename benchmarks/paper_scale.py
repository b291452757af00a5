"""paper_scale: the paper's TED Gesture model (preset ``ted_gesture``, 6.46 M parameters) on a CPU,
our sampler against the authors' sampling loop, side by side in one process.

Speed. :meth:`DiffGesture.sample` (DDPM-500, smooth sampling, guidance 1.15) and the authors'
loop re-implemented in :mod:`benchmarks.authors_sampler` (their per-frame noise loop, their
guidance mix, the same timm blocks and weights) are timed in turns, repeat after repeat (ours,
theirs; theirs, ours; ...), at batch 1 and 32 with 1 and 2 threads. Every speed-up is the ratio of
the two within a repeat (the authors' time / ours: above 1 ours is faster), reported as the median
over repeats with its min, max and quartiles. A change of the machine's load hits both alike, so
the ratio holds on a busy machine where absolute seconds do not; the process CPU time of every
call is kept as well (with one thread it moves less than wall time under load). Before timing,
the two are checked to give the same sample for the same noise (:func:`equivalence`).

Where the time goes at batch 1, in the same turns: the bare denoiser forwards on prebuilt inputs
at batch 2 and the context (the audio encoder, once); the rest of a step (noise, guidance mix,
update, Python) is ``(sample - context - forwards) / T``. The options, on a 50-step chain in turns
with plain ``no_grad`` sampling: ``torch.inference_mode`` and ``torch.compile`` of the denoiser
(with its compile time); CUDA graphs need a GPU and are not measured here. The FLOP ceiling: the
FLOPs of one guided step (one denoiser forward at batch 2, counted with FlopCounterMode) over the
machine's 1024 x 1024 float32 matmul rate at each thread count, x 500. A row whose repeats
differ by more than 25% says it is too noisy to read.

Weights are random (speed only). A chain shorter than 500 steps (``--quick``: 50; batch 32 in a
full run: :data:`STEPS`) is timed with the same weights under a schedule of that many steps (the
same work per step) and scaled to 500. The stabilizer's per-frame region (1 < t < 25) is then a
larger share of the chain, which favours the faster noise draw; ``extrapolation_bias`` in the JSON
bounds that share of the ratio from the timed cost of the two noise draws.
"""

from __future__ import annotations

import copy
import os
import statistics

import torch

from diffgesture_lite import DiffGesture, preset
from diffgesture_lite.clip import AUDIO_LEN
from diffgesture_lite.stabilizer import AUTHORS_T0, Smooth

from .authors_sampler import authors_denoise, authors_noise, authors_sample, replay
from .flops import count_flops, matmul_gflops
from .report import row
from .runner import Options
from .timing import num_threads, stats, time_interleaved, time_once

THREADS = (1, 2)
BATCHES = (1, 32)
FULL_STEPS = 500
STEPS = {1: 500, 32: 50}        # the chain timed per batch in a full run (scaled to 500)
QUICK_STEPS = 50
REPEATS = {1: 5, 32: 3}         # a full run; --quick: 3 and 2
OPTION_STEPS = 50               # the chain on which inference_mode and torch.compile are timed
BARE_FORWARDS = 50              # bare forwards timed per repeat (scaled to the chain)
EQUIVALENCE_STEPS = 40          # a short schedule on the same weights, for the same-noise check


def _threads(n: int) -> str:
    return f"{n} thread{'s' if n != 1 else ''}"


# ----------------------------------------------------------------------------------------------
# inputs and the models
# ----------------------------------------------------------------------------------------------


def inputs(cfg, B: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Seed poses (B, n_pre, C) and audio (B, 36267), small random values."""
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, cfg.n_pre_poses, cfg.pose_dim, generator=g) * 0.1,
            torch.randn(B, AUDIO_LEN, generator=g) * 0.1)


def with_steps(model: DiffGesture, steps: int) -> DiffGesture:
    """The same weights under a schedule of ``steps`` diffusion steps (the schedule is no weight)."""
    if steps == model.schedule.num_steps:
        return model
    other = DiffGesture(model.cfg.replace(diffusion_steps=steps)).eval()
    other.load_state_dict(model.state_dict())
    return other


def ratio_stats(num: list[float], den: list[float]) -> dict:
    """num[i] / den[i] per repeat: median, quartiles, min, max and every value."""
    r = [a / b for a, b in zip(num, den)]
    q = statistics.quantiles(r, n=4, method="inclusive") if len(r) > 1 else [r[0]] * 3
    return {"median": statistics.median(r), "q1": q[0], "q3": q[2], "min": min(r), "max": max(r),
            "per_repeat": r, "repeats": len(r)}


# ----------------------------------------------------------------------------------------------
# the same sample for the same noise
# ----------------------------------------------------------------------------------------------


def equivalence(model: DiffGesture, steps: int = EQUIVALENCE_STEPS, B: int = 2) -> dict:
    """Ours against the authors' loop on the same weights, with ``steps`` diffusion steps.

    * ``replay``: the noise the authors' loop drew (x_T and every z(t), per-frame region
      included) handed to ``DiffGesture.sample``;
    * ``naive_same_generator``: ``t0 = 1`` (no per-frame region) against the ``naive``
      strategy, both from the same seeded generator (the same draws in the same order).

    The tolerance, 1e-6 of the sample's largest value per step, is float32 round-off.
    """
    m = with_steps(model, steps)
    seed, audio = inputs(m.cfg, B, seed=1)
    rec: dict = {}
    theirs = authors_sample(m, seed, audio, generator=torch.Generator().manual_seed(3), record=rec)
    ours = m.sample(seed, audio, **replay(rec, steps))
    theirs_naive = authors_sample(m, seed, audio, t0=1, generator=torch.Generator().manual_seed(4))
    ours_naive = m.sample(seed, audio, strategy="naive", generator=torch.Generator().manual_seed(4))
    scale = float(theirs.abs().max())
    tol = 1e-6 * scale * steps
    out = {"steps": steps, "batch": B, "max_abs_value": scale, "tolerance": tol,
           "replay_max_abs_diff": float((theirs - ours).abs().max()),
           "naive_same_generator_max_abs_diff": float((theirs_naive - ours_naive).abs().max())}
    out["equal"] = out["replay_max_abs_diff"] <= tol and out["naive_same_generator_max_abs_diff"] <= tol
    if not out["equal"]:
        raise AssertionError(f"the authors' loop and DiffGesture.sample disagree for the same noise: {out}")
    return out


# ----------------------------------------------------------------------------------------------
# timing
# ----------------------------------------------------------------------------------------------


def _summary(times: dict, cpu: dict, pairs: dict) -> dict:
    """Seconds (wall and CPU) of every function and the per-repeat ratios named in ``pairs``."""
    return {"seconds": {k: stats(v) for k, v in times.items()},
            "cpu_seconds": {k: stats(v) for k, v in cpu.items()},
            "per_repeat": times, "cpu_per_repeat": cpu,
            **{name: ratio_stats(times[a], times[b]) for name, (a, b) in pairs.items()},
            **{name + "_cpu": ratio_stats(cpu[a], cpu[b]) for name, (a, b) in pairs.items()}}


def side_by_side(model: DiffGesture, B: int, repeats: int, breakdown: bool) -> dict:
    """Ours and the authors' loop in turns at batch B; with ``breakdown`` also bare denoiser
    forwards and the context, in the same turns."""
    cfg, T = model.cfg, model.schedule.num_steps
    seed, audio = inputs(cfg, B)
    fns = {"ours": lambda: model.sample(seed, audio, generator=torch.Generator().manual_seed(0)),
           "authors": lambda: authors_sample(model, seed, audio, generator=torch.Generator().manual_seed(0))}
    with torch.no_grad():
        both = torch.cat([model.context(seed, audio), model.null(B)], 0)      # (2B, N, ctx_dim)
        x2 = torch.randn(2 * B, cfg.n_poses, cfg.pose_dim)                    # (2B, N, C)
        beta2 = model.schedule.betas[torch.full((2 * B,), T // 2)]            # (2B,)
        # warm-up: one forward each way at this batch and a short sample (allocator, caches)
        model.denoiser(x2, beta2, both)
        authors_denoise(model.denoiser, x2, beta2, both)
        model.sample(seed, audio, sampler="ddim", ddim_steps=2)
    n_bare = min(BARE_FORWARDS, T)
    if breakdown:
        def bare():                                                           # forwards, nothing else
            with torch.no_grad():
                for _ in range(n_bare):
                    model.denoiser(x2, beta2, both)

        def context():
            with torch.no_grad():
                model.context(seed, audio)

        fns.update(bare_forwards=bare, context=context)
    cpu: dict = {}
    times = time_interleaved(fns, repeats, warmup=0, rotate=True, cpu=cpu)
    out = _summary(times, cpu, {"speedup": ("authors", "ours")})
    if breakdown:   # per repeat (the calls of one repeat ran under the same load), then the median
        out["breakdown"] = {"forwards_timed": n_bare, "context_ms": out["seconds"]["context"]["median"] * 1e3}
        for clock, t in (("wall", times), ("cpu", cpu)):
            forward = [f / n_bare for f in t["bare_forwards"]]                  # one forward at batch 2
            step = [(a - c) / T for a, c in zip(t["ours"], t["context"])]      # one guided step
            out["breakdown"][clock] = {
                "forward_ms_per_step": statistics.median(forward) * 1e3, "step_ms": statistics.median(step) * 1e3,
                "forward_share": ratio_stats(forward, step)}
    return out


def profile_forward(model: DiffGesture, calls: int = 20, top: int = 8) -> dict:
    """The operators of the guided forward at batch 1 (one denoiser call at batch 2) by self CPU
    time under ``torch.profiler``, their share of it and their count per forward."""
    from torch.profiler import ProfilerActivity, profile

    cfg, T = model.cfg, model.schedule.num_steps
    seed, audio = inputs(cfg, 1)
    with torch.no_grad():
        both = torch.cat([model.context(seed, audio), model.null(1)], 0)          # (2, N, ctx_dim)
        x2, beta2 = torch.randn(2, cfg.n_poses, cfg.pose_dim), model.schedule.betas[torch.full((2,), T // 2)]
        model.denoiser(x2, beta2, both)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(calls):
                model.denoiser(x2, beta2, both)
    ops = [e for e in prof.key_averages() if e.self_cpu_time_total > 0]
    total = sum(e.self_cpu_time_total for e in ops)
    ops.sort(key=lambda e: -e.self_cpu_time_total)
    return {"calls": calls, "operators_per_forward": sum(e.count for e in ops) / calls,
            "self_cpu_ms_per_forward": total / calls / 1e3,
            "top": [{"op": e.key, "share": e.self_cpu_time_total / total, "count_per_forward": e.count / calls}
                    for e in ops[:top]]}


def options(model: DiffGesture, threads: tuple[int, ...], repeats: int) -> dict:
    """``torch.inference_mode`` and ``torch.compile`` against plain sampling (``no_grad``, eager)
    at batch 1, in turns, at each thread count.

    The compiled model is a copy with ``copy.denoiser.compile(dynamic=False)``
    (``nn.Module.compile``: in place, the state dict unchanged), which is how a user opts in. Its
    compile time is that of the first call (torch's on-disk cache can shorten a later process's),
    and its largest difference from eager on one forward is kept. A compile failure (no C++
    compiler, an unsupported op) is reported, not raised.
    """
    cfg, T = model.cfg, model.schedule.num_steps
    seed, audio = inputs(cfg, 1)
    with torch.no_grad():
        both = torch.cat([model.context(seed, audio), model.null(1)], 0)          # (2, N, ctx_dim)
    x2, beta2 = torch.randn(2, cfg.n_poses, cfg.pose_dim), model.schedule.betas[torch.full((2,), T // 2)]

    def sample(m):
        return lambda: m.sample(seed, audio, generator=torch.Generator().manual_seed(0))

    def inference_mode():
        with torch.inference_mode():
            model.sample(seed, audio, generator=torch.Generator().manual_seed(0))

    fns = {"no_grad": sample(model), "inference_mode": inference_mode}
    out: dict = {"steps": T, "compile": {"how": "model.denoiser.compile(dynamic=False) (inductor, default mode)"}}
    fast = copy.deepcopy(model)
    try:
        fast.denoiser.compile(dynamic=False)
        with num_threads(threads[-1]), torch.no_grad():
            out["compile"]["seconds"] = time_once(lambda: fast.denoiser(x2, beta2, both))   # compiles
            diff = fast.denoiser(x2, beta2, both) - model.denoiser(x2, beta2, both)
            out["compile"]["max_abs_diff_vs_eager"] = float(diff.abs().max())
        fns["compiled"] = sample(fast)
    except Exception as e:  # say why, keep eager
        out["compile"]["error"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    pairs = {"inference_mode_speedup": ("no_grad", "inference_mode")}
    if "compiled" in fns:
        pairs["compile_speedup"] = ("no_grad", "compiled")
    out["per_threads"] = {}
    for th in threads:
        with num_threads(th):
            cpu: dict = {}
            times = time_interleaved(fns, repeats, warmup=1, rotate=True, cpu=cpu)
        out["per_threads"][th] = _summary(times, cpu, pairs)
    return out


def extrapolation_bias(B: int, steps: int, t0: int = AUTHORS_T0, number: int = 50) -> dict:
    """How much scaling a chain of ``steps`` to 500 favours ours, at most: the scaled chain counts
    ``(500 / steps - 1) (t0 - 2)`` steps of the per-frame region more than a 500-step chain has,
    each costing the authors' noise draw minus ours (both timed here, per step, at t = 10)."""
    cfg = preset("ted_gesture")
    shape, g = (B, cfg.n_poses, cfg.pose_dim), torch.Generator().manual_seed(0)
    strategy = Smooth("quadratic", t0, FULL_STEPS)
    times = time_interleaved({"authors": lambda: [authors_noise(shape, 10, t0, g) for _ in range(number)],
                              "ours": lambda: [strategy.sample(shape, 10, generator=g) for _ in range(number)]},
                             repeats=5, warmup=1)
    per_step = {k: statistics.median(v) / number for k, v in times.items()}
    extra_steps = (FULL_STEPS / steps - 1) * (t0 - 2)
    return {"extra_smooth_steps": extra_steps, "noise_seconds_per_step": per_step,
            "extra_seconds_per_500": max(per_step["authors"] - per_step["ours"], 0.0) * extra_steps}


# ----------------------------------------------------------------------------------------------
# the benchmark
# ----------------------------------------------------------------------------------------------


def contention() -> dict:
    """The load when the run started: contended if the 1-minute load average reaches the CPUs."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"cpus": cpus, "load_average_1min": load, "contended": load is not None and load >= cpus}


def run(opts: Options) -> dict:
    threads = (opts.threads,) if opts.threads else THREADS
    steps = {B: opts.pick(STEPS[B], QUICK_STEPS) for B in BATCHES}
    repeats = {B: opts.pick(REPEATS[B], 3 if B == 1 else 2) for B in BATCHES}
    busy = contention()
    torch.manual_seed(0)
    model = DiffGesture(preset("ted_gesture", diffusion_steps=FULL_STEPS)).eval()
    cfg = model.cfg
    with num_threads(1):
        eq = equivalence(model)

    side: dict = {}
    for th in threads:
        for B in BATCHES:
            m = with_steps(model, steps[B])
            with num_threads(th):
                r = side_by_side(m, B, repeats[B], breakdown=(B == 1))
                r["steps_timed"], r["scale_to_500"] = steps[B], FULL_STEPS / steps[B]
                if steps[B] < FULL_STEPS:
                    bias = extrapolation_bias(B, steps[B])
                    bias["fraction_of_ours"] = (bias["extra_seconds_per_500"]
                                                / (r["seconds"]["ours"]["median"] * r["scale_to_500"]))
                    r["extrapolation_bias"] = bias
            side[f"threads_{th}_batch_{B}"] = r
    opt = options(with_steps(model, OPTION_STEPS), threads, repeats=opts.pick(6, 3))

    ceilings, prof = {}, None
    seed, audio = inputs(cfg, 1)
    with torch.no_grad():
        both = torch.cat([model.context(seed, audio), model.null(1)], 0)        # (2, N, ctx_dim)
    x2 = torch.randn(2, cfg.n_poses, cfg.pose_dim)
    beta2 = model.schedule.betas[torch.full((2,), FULL_STEPS // 2)]
    with torch.no_grad():
        flops_step = count_flops(lambda: model.denoiser(x2, beta2, both))
    for th in threads:
        with num_threads(th):
            mm = matmul_gflops(repeats=opts.pick(20, 5))
            r = side[f"threads_{th}_batch_1"]
            per_clip = r["seconds"]["ours"]["median"] * r["scale_to_500"]
            ceiling_s = flops_step["total"] * FULL_STEPS / (mm["gflops"] * 1e9)
            ceilings[th] = {"matmul": mm, "ceiling_seconds_per_clip": ceiling_s, "seconds_per_clip": per_clip,
                            "forward_flop_ms": flops_step["total"] / (mm["gflops"] * 1e9) * 1e3,
                            "time_per_clip_over_ceiling": per_clip / ceiling_s}
    with num_threads(threads[0]):
        prof = profile_forward(model)

    settings = {"preset": "ted_gesture", "n_parameters": model.n_parameters(), "threads": list(threads),
                "batches": list(BATCHES), "guidance": cfg.guidance, "noise": "smooth (default), t0 = 25",
                "steps_timed": steps, "repeats": repeats, "option_steps": OPTION_STEPS, "contention": busy,
                "timing": "ours and the authors' loop in turns within every repeat (the order rotating); "
                          "speed-up = authors / ours per repeat, median and spread over repeats; wall "
                          "and process CPU seconds",
                "not_measured": "CUDA graphs (no GPU on this machine)"}
    measurements = {"equivalence": eq, "side_by_side": side, "options": opt, "profile_forward": prof,
                    "flops_per_guided_step": flops_step, "ceiling": ceilings}
    return {"settings": settings, "measurements": measurements, "rows": make_rows(settings, measurements)}


def _noisy(r: dict) -> str:
    return "too noisy to read (repeats differ by over 25%): " if r["max"] > 1.25 * r["min"] else ""


def _spread(r: dict) -> str:
    return f"{_noisy(r)}median of {r['repeats']} alternating repeats, range {r['min']:.3f}-{r['max']:.3f}"


def make_rows(settings: dict, m: dict) -> list[dict]:
    """The README rows from a result's settings and measurements (JSON keys: thread counts as
    strings after a round trip, so they are looked up by ``str``)."""
    busy, threads, guidance = settings["contention"], settings["threads"], settings["guidance"]
    under = (f"; under contention (load {busy['load_average_1min']:.1f} on {busy['cpus']} CPUs)"
             if busy["contended"] else "")
    both = " / ".join(str(th) for th in threads) + f" thread{'s' if threads != [1] else ''}"
    side, opt, ceil = m["side_by_side"], m["options"], {str(k): v for k, v in m["ceiling"].items()}
    per_th = {str(k): v for k, v in opt["per_threads"].items()}

    def several(fmt, values):
        return " / ".join(fmt(v) for v in values)

    rows = []
    for th in threads:
        for B in settings["batches"]:
            r = side[f"threads_{th}_batch_{B}"]
            sec, k = r["seconds"], r["scale_to_500"]
            scaled = f"{r['steps_timed']} steps timed, x{k:g}; " if k != 1 else ""
            rows.append(row(
                f"authors' loop / ours, DDPM-500, batch {B}, {_threads(th)}", r["speedup"]["median"], "x",
                display=f"{r['speedup']['median']:.2f}x",
                note=f"{scaled}{_spread(r['speedup'])}; CPU time {r['speedup_cpu']['median']:.3f}x; ours "
                     f"{sec['ours']['median'] * k:.3g} s, authors {sec['authors']['median'] * k:.3g} s per batch{under}"))
    b = [side[f"threads_{th}_batch_1"]["breakdown"] for th in threads]
    rows.append(row(
        f"denoiser forward share of a guided step, batch 1, {both}", 100 * b[0]["wall"]["forward_share"]["median"], "%",
        display=several(lambda x: f"{100 * x['wall']['forward_share']['median']:.0f}%", b),
        note="forward " + several(lambda x: f"{x['wall']['forward_ms_per_step']:.3g}", b) + " ms of a "
             + several(lambda x: f"{x['wall']['step_ms']:.3g}", b) + " ms step; CPU time "
             + several(lambda x: f"{100 * x['cpu']['forward_share']['median']:.0f}%", b) + "; its FLOPs alone: "
             + several(lambda th: f"{ceil[str(th)]['forward_flop_ms']:.3g}", threads) + f" ms at the matmul rate{under}"))
    prof = m["profile_forward"]
    rows.append(row(f"operators per guided forward, batch 1, {_threads(threads[0])}", prof["operators_per_forward"],
                    note=f"{prof['self_cpu_ms_per_forward']:.3g} ms self CPU time under the profiler; largest: "
                         f"{prof['top'][0]['op']} {100 * prof['top'][0]['share']:.0f}%"))
    for key, what, extra in (("inference_mode_speedup", "no_grad / inference_mode sampling", ""),
                             ("compile_speedup", "eager / torch.compile denoiser", "; opt-in")):
        found = [per_th[str(th)][key] for th in threads if key in per_th[str(th)]]
        if len(found) != len(threads):
            continue
        cpu = [per_th[str(th)][key + "_cpu"]["median"] for th in threads]
        compiled = (f"; the first call (compiling) took {opt['compile']['seconds']:.0f} s"
                    if key == "compile_speedup" else "")
        ranges = "; ".join(f"{_threads(th)}: {_noisy(x)}range {x['min']:.3f}-{x['max']:.3f}"
                           for th, x in zip(threads, found))
        rows.append(row(f"{what}, batch 1, {both}", found[0]["median"], "x",
                        display=several(lambda x: f"{x['median']:.2f}x", found),
                        note=f"medians of {found[0]['repeats']} alternating repeats of {settings['option_steps']}-step "
                             f"chains; {ranges}; CPU time " + several(lambda x: f"{x:.3f}x", cpu)
                             + f"{compiled}{extra}{under}"))
    if "error" in opt["compile"]:
        rows.append(row("torch.compile denoiser (opt-in)", None, note=f"failed: {opt['compile']['error']}"))
    c = [ceil[str(th)] for th in threads]
    rows += [
        row(f"DDPM-500 seconds per clip (ours), batch 1, {both}", c[0]["seconds_per_clip"], "s",
            display=several(lambda x: f"{x['seconds_per_clip']:.3g}", c) + " s", note=f"guidance {guidance}{under}"),
        row(f"ceiling: FLOPs of 500 guided steps / matmul rate, {both}", c[0]["ceiling_seconds_per_clip"], "s",
            display=several(lambda x: f"{x['ceiling_seconds_per_clip']:.3g}", c) + " s",
            note=f"{m['flops_per_guided_step']['total'] / 1e6:.0f} MFLOP per step, "
                 + several(lambda x: f"{x['matmul']['gflops']:.3g}", c) + " GFLOP/s"),
        row(f"time per clip / ceiling, {both}", c[0]["time_per_clip_over_ceiling"], "x",
            display=several(lambda x: f"{x['time_per_clip_over_ceiling']:.2f}x", c)),
    ]
    return rows
