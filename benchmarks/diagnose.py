"""Where a trained model's tremble comes from (see the tremble measurements of diffgesture_lite.metrics).

    python -m benchmarks.diagnose [--model DIR] --name NAME   # -> benchmarks/results/diagnostics_NAME.json

Writes the per-t denoising errors (own audio and another talk's audio), the jerk of x_t and of
the x0 estimate along one guided DDPM-500 chain (smooth noise), and the final jerk when the
per-frame noise is switched off below t, on held-out windows of the synthetic test split.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from diffgesture_lite.checkpoint import load_model
from diffgesture_lite.data import SyntheticCoSpeech
from diffgesture_lite.metrics import error_by_t, jitter_along_chain, jitter_injected

from .runner import RESULTS as RESULTS_DIR


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=None, help="checkpoint folder (default: the shipped model)")
    p.add_argument("--name", required=True, help="results go to benchmarks/results/diagnostics_NAME.json "
                   "(notebook 09 reads paper_recipe and course_recipe)")
    p.add_argument("--n", type=int, default=64, help="test windows for the error curves")
    args = p.parse_args(argv)
    out = RESULTS_DIR / f"diagnostics_{args.name}.json"
    t = time.perf_counter()
    model = load_model(args.model)
    test = SyntheticCoSpeech("test", model.cfg.skeleton, n_talks=4)
    other = torch.roll(test.audio, len(test) // 2, 0)
    res = {"model": str(args.model or "shipped"), "config": model.cfg.to_dict(),
           "error_own_audio": error_by_t(model, test, n=args.n),
           "error_other_audio": error_by_t(model, test, n=args.n, audio=other),
           "chain": jitter_along_chain(model, test, n=32),
           "injected": jitter_injected(model, test, n=32),
           "seconds": None, "torch": torch.__version__}
    res["seconds"] = round(time.perf_counter() - t, 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    e, o = res["error_own_audio"], res["error_other_audio"]
    for i, tt in enumerate(e["t"]):
        print(f"t={tt:4d} eps {e['eps_mse'][i]:.4f} (other {o['eps_mse'][i]:.4f})  x0 {e['x0_mse'][i]:.5f} "
              f"(other {o['x0_mse'][i]:.5f})  x0 velocity {e['x0_vel_mse'][i]:.6f}")
    c = res["chain"]
    print("chain jerk x_t:", [round(v, 1) for v in c["jerk_x_t"]])
    print("chain jerk x0_hat:", [round(v, 1) for v in c["jerk_x0_hat"]], "final", round(c["jerk_final"], 1),
          "truth", round(c["jerk_truth"], 1))
    print("noise off below t:", dict(zip(res["injected"]["quiet_below"], [round(v, 1) for v in res["injected"]["jerk"]])))
    return res


if __name__ == "__main__":
    main()
