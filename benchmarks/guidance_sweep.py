"""guidance_sweep: classifier-free guidance scale s against FGD, BC, Diversity and jitter.

The shipped model on the whole synthetic test split with the paper's sampler (DDPM-500, smooth
sampling t0 = 25), for s in {0, 1, 1.15, 1.5, 2, 3} (0: the null context alone, 1: the
conditional model alone, 1.15: the authors' value) and two sampler seeds, so that the spread
between seeds shows how much of a difference is noise. Every run of one seed starts from the same
x_T. Notebook 04 reads ``benchmarks/results/guidance_sweep.json``.

    python -m benchmarks.guidance_sweep [--model DIR] [--test-talks 10] [--seeds 0 1] [--guidance 0 1 1.15 ...]
    python -m benchmarks.guidance_sweep --table --readme README.md    # the README's table, from the results

43 minutes with one thread on a 2-core machine shared with four other jobs (s = 0 and s = 1 run
one forward per step, the others two); less on a free core.
The file is rewritten after every run (``"complete": false`` until the last), so a stopped run
leaves what it finished.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from diffgesture_lite.checkpoint import load_model
from diffgesture_lite.data import SyntheticCoSpeech
from diffgesture_lite.evaluate import make_scorer, sample_split
from diffgesture_lite.metrics import load_feature_extractor

from .runner import RESULTS as RESULTS_DIR

RESULTS = RESULTS_DIR / "guidance_sweep.json"  # shipped: notebook 04 reads it
GUIDANCE = (0.0, 1.0, 1.15, 1.5, 2.0, 3.0)
SEEDS = (0, 1)
METRICS = ("FGD", "BC", "Diversity", "acceleration", "jerk")


def summarise(rows: dict) -> dict:
    """{seed: row} -> {metric: {"mean", "min", "max"}} over the seeds."""
    out = {}
    for k in METRICS:
        v = [r[k] for r in rows.values()]
        out[k] = {"mean": sum(v) / len(v), "min": min(v), "max": max(v)}
    return out


def table(results: dict) -> str:
    """The sweep as a Markdown table: mean over seeds, and the seeds' range of FGD."""
    gt = results["ground truth"]
    lines = ["| guidance s | FGD (seeds' range) | BC | Diversity | jerk |", "|---|---|---|---|---|",
             f"| ground truth | 0 | {gt['BC']:.3f} | {gt['Diversity']:.2f} | {gt['jerk']:.1f} |"]
    for key, m in results["summary"].items():
        lines.append(f"| {key} | {m['FGD']['mean']:.2f} ({m['FGD']['min']:.2f}-{m['FGD']['max']:.2f}) | "
                     f"{m['BC']['mean']:.3f} | {m['Diversity']['mean']:.2f} | {m['jerk']['mean']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, help="checkpoint folder (default: the shipped model)")
    p.add_argument("--test-talks", type=int, default=10, help="test talks (21 windows each; default: all 10)")
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    p.add_argument("--guidance", type=float, nargs="+", default=list(GUIDANCE))
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--table", action="store_true", help="only print the table of the results (no sampling)")
    p.add_argument("--readme", default=None, help="README to update between <!-- guidance --> markers")
    args = p.parse_args(argv)
    if args.table:
        if not args.out.is_file():
            p.error(f"no results at {args.out}: run python -m benchmarks.guidance_sweep first")
        results = json.loads(args.out.read_text())
        print(table(results))
        if args.readme:
            from diffgesture_lite.evaluate import write_between_markers
            write_between_markers(args.readme, "guidance", table(results))
        return results
    if any(s < 0 for s in args.guidance):
        p.error("guidance scales must be >= 0")
    model = load_model(args.model)
    sk = model.cfg.skeleton
    test = SyntheticCoSpeech("test", sk, n_talks=args.test_talks)
    score = make_scorer(test, SyntheticCoSpeech("train", sk), load_feature_extractor(), seed=0)
    out = {"ground truth": score(test.poses), "runs": {}, "summary": {}, "guidance": args.guidance,
           "seeds": args.seeds, "clips": len(test), "sampler": "ddpm-500, smooth t0=25 (quadratic)",
           "model": str(args.model or "shipped"), "model_info": model.meta.get("info", {}),
           "torch": torch.__version__, "threads": torch.get_num_threads(), "complete": False}
    t_all = time.perf_counter()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for s in args.guidance:
        key = f"{s:g}"
        out["runs"][key] = {}
        for seed in args.seeds:
            t = time.perf_counter()
            poses = sample_split(model, test, seed=seed, sampler="ddpm", guidance=s)
            row = score(poses, time.perf_counter() - t)
            out["runs"][key][str(seed)] = row
            print(f"s = {key:>4s} seed {seed}: FGD {row['FGD']:.3f} BC {row['BC']:.3f} Div {row['Diversity']:.2f} "
                  f"acc {row['acceleration']:.2f} jerk {row['jerk']:.1f} ({row['seconds']:.0f} s)", flush=True)
        out["summary"][key] = summarise(out["runs"][key])
        out["seconds"] = round(time.perf_counter() - t_all, 1)
        args.out.write_text(json.dumps(out, indent=2))
    out["complete"] = True
    args.out.write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
