"""Command line: ``python -m diffgesture_lite <command>`` (console script ``diffgesture-lite``).

Commands: ``demo``, ``generate``, ``train``, ``train-ae``, ``evaluate``. Bad input ends with a
non-zero exit status and one line on stderr saying what was wrong.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

__all__ = ["main"]


class UsageError(Exception):
    """Bad input from the user: reported as one line, no traceback."""


def _positive(kind):
    def parse(s):
        try:
            v = kind(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {s!r}") from None
        if v <= 0:
            raise argparse.ArgumentTypeError(f"expected a positive number, got {s}")
        return v
    return parse


# ----------------------------------------------------------------------------------------------
# train / train-ae
# ----------------------------------------------------------------------------------------------


def cmd_train(args) -> dict:
    import torch

    from .checkpoint import save_model
    from .config import preset
    from .data import SyntheticCoSpeech
    from .model import DiffGesture
    from .train import RECIPES, train

    out = Path(args.out)
    if (out / "model.safetensors").exists() and not args.overwrite:
        raise UsageError(f"{out} already holds a checkpoint; pass --overwrite to replace it")
    ctx = args.context
    if len(ctx) != 3 or set(ctx) - {"0", "1"}:
        raise UsageError(f"--context takes three 0/1 digits (audio, text, speaker), got {ctx!r}")
    cfg = preset(args.preset, backbone=args.backbone, use_audio=ctx[0] == "1", use_text=ctx[1] == "1",
                 use_speaker=ctx[2] == "1")
    recipe = args.recipe or ("course" if args.preset == "tiny" else "paper")
    torch.manual_seed(args.seed)
    tr = SyntheticCoSpeech("train", cfg.skeleton, seed=args.data_seed, n_talks=args.talks)
    va = SyntheticCoSpeech("val", cfg.skeleton, seed=args.data_seed)
    model = DiffGesture(cfg)
    hist = train(model, tr, va, steps=args.steps, max_seconds=args.minutes * 60 if args.minutes else None,
                 batch_size=args.batch_size, seed=args.seed, val_every=args.val_every, progress=not args.quiet,
                 **RECIPES[recipe])
    info = {"command": " ".join(["python -m diffgesture_lite", *sys.argv[1:]]), "steps": hist["step"][-1],
            "seconds": round(hist["seconds"], 1), "final_val_loss": hist["val_loss"][-1], "seed": args.seed,
            "data_seed": args.data_seed, "batch_size": args.batch_size, "recipe": recipe,
            "train_settings": RECIPES[recipe], "train_talks": len(tr.talks), "torch": torch.__version__,
            "threads": torch.get_num_threads()}
    save_model(model, out, mean_dir=tr.mean_dir, info=info, overwrite=args.overwrite)
    (out / "history.json").write_text(json.dumps({k: hist[k] for k in ("val_step", "val_loss")} | {
        "loss_every_50": [sum(hist["loss"][i:i + 50]) / len(hist["loss"][i:i + 50]) for i in range(0, len(hist["loss"]), 50)]}))
    print(f"trained {info['steps']} steps in {info['seconds']} s, val loss {info['final_val_loss']:.4f}; wrote {out}")
    return info


def cmd_train_ae(args) -> dict:
    from .data import SyntheticCoSpeech
    from .metrics import save_feature_extractor, train_pose_autoencoder

    out = Path(args.out)
    if out.with_suffix(".safetensors").exists() and not args.overwrite:
        raise UsageError(f"{out.with_suffix('.safetensors')} exists; pass --overwrite to replace it")
    tr = SyntheticCoSpeech("train", args.skeleton, seed=args.data_seed)
    te = SyntheticCoSpeech("test", args.skeleton, seed=args.data_seed)
    ae, losses = train_pose_autoencoder(tr.poses, steps=args.steps, seed=args.seed, progress=not args.quiet)
    import torch
    with torch.no_grad():
        test_mse = float(torch.nn.functional.mse_loss(ae(te.poses), te.poses))
    info = {"steps": args.steps, "seed": args.seed, "train_mse_last100": sum(losses[-100:]) / 100,
            "test_mse": test_mse, "test_pose_var": float(te.poses.var())}
    save_feature_extractor(ae, out, info)
    print(f"pose auto-encoder: test MSE {test_mse:.5f} (pose variance {info['test_pose_var']:.5f}); wrote {out}.*")
    return info


# ----------------------------------------------------------------------------------------------
# generate / demo / evaluate
# ----------------------------------------------------------------------------------------------


def _load(model_dir):
    from .checkpoint import CheckpointError, load_model

    try:
        return load_model(model_dir)
    except CheckpointError as e:
        raise UsageError(str(e)) from None


def _sample_kw(args) -> dict:
    return dict(noise=args.strategy, t0=args.t0, schedule=args.schedule, guidance=args.guidance,
                sampler=args.sampler, steps=args.steps)


def _render(path: Path, audio, dirs_list, titles, onsets, skeleton):
    from .data import FPS
    from .skeleton import animate, dirs_to_joints, save_gif

    joints = [dirs_to_joints(d, skeleton) for d in dirs_list]
    anim = animate(joints, skeleton, titles=titles, audio=audio, onsets=onsets)
    return save_gif(anim, path, fps=FPS)


def _generate(model, audio, args):
    import torch

    from .longseq import generate_long
    from .skeleton import normalize_dirs

    g = torch.Generator().manual_seed(args.seed)
    t = time.perf_counter()
    poses = generate_long(model, audio, generator=g, **_sample_kw(args))  # (T, C) model space
    seconds = time.perf_counter() - t
    dirs = normalize_dirs(poses + model.mean_dir, model.cfg.skeleton).numpy()
    return dirs, seconds


def cmd_generate(args) -> dict:
    import numpy as np

    from .data import FPS
    from .longseq import load_audio
    from .metrics import audio_beats
    from .skeleton import dirs_to_joints

    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".npz"):
        raise UsageError(f"--out must end in .gif or .npz, got {out.name!r}")
    if out.exists() and not args.overwrite:
        raise UsageError(f"{out} exists; pass --overwrite to replace it")
    audio = load_audio(args.audio)
    model = _load(args.model)
    dirs, seconds = _generate(model, audio, args)
    sk = model.cfg.skeleton
    if out.suffix.lower() == ".npz":
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, dirs=dirs, joints=dirs_to_joints(dirs, sk), fps=FPS)
    else:
        _render(out, audio, [dirs], ["generated"], audio_beats(audio)[0], sk)
    print(f"generated {len(dirs)} frames ({len(dirs) / FPS:.1f} s) in {seconds:.1f} s; wrote {out}")
    return {"out": str(out)}


def cmd_demo(args) -> dict:
    import numpy as np

    from .data import FPS, SR, make_talk
    from .metrics import audio_beats, beat_consistency, jitter, train_mean_change
    from .skeleton import dirs_to_joints

    t_all = time.perf_counter()
    out = Path(args.out_dir)
    model = _load(args.model)
    sk = model.cfg.skeleton
    talk = make_talk(args.talk, "test", sk, seconds=args.seconds)
    audio = talk.audio[: int(talk.seconds * SR)]
    dirs, seconds = _generate(model, audio, args)
    mc = train_mean_change(sk)
    onsets = audio_beats(audio)[0]
    T = len(dirs)
    report = {
        "talk": args.talk, "seconds_of_audio": round(T / FPS, 2), "sampling": _sample_kw(args) | {"seed": args.seed},
        "BC": {"generated": beat_consistency(dirs[None], mc, onsets=[onsets], skeleton=sk),
               "ground_truth": beat_consistency(talk.dirs[None, :T], mc, onsets=[onsets], skeleton=sk)},
        "jitter": {"generated": jitter(dirs, sk), "ground_truth": jitter(talk.dirs[:T], sk)},
        "timings_s": {"generation": round(seconds, 2)},
    }
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "demo.npz", dirs=dirs, joints=dirs_to_joints(dirs, sk), fps=FPS)
    t = time.perf_counter()
    gif = _render(out / "demo.gif", audio, [dirs, talk.dirs[:T]], ["DiffGesture (tiny)", "ground truth"], onsets, sk)
    report["timings_s"]["gif"] = round(time.perf_counter() - t, 2)
    report["timings_s"]["total"] = round(time.perf_counter() - t_all, 2)
    (out / "demo.json").write_text(json.dumps(report, indent=2))
    print(f"BC {report['BC']['generated']:.3f} (ground truth {report['BC']['ground_truth']:.3f}); wrote:")
    for f in (gif, out / "demo.npz", out / "demo.json"):
        print(f"  {f}")
    return report


def cmd_evaluate(args) -> dict:
    from .evaluate import evaluate, results_table, save_result, write_between_markers

    model = _load(args.model)
    res = evaluate(model, seed=args.seed, **_sample_kw(args))
    save_result(res, args.out)
    table = results_table(res)
    print(table)
    if args.readme:
        write_between_markers(args.readme, "results", table)
        print(f"updated the results table in {args.readme}")
    return res


def _add_sampling(p):
    from .stabilizer import SCHEDULES, STRATEGIES

    p.add_argument("--model", default=None, help="checkpoint folder (default: the shipped assets/tiny_model)")
    p.add_argument("--strategy", default="smooth", choices=STRATEGIES, help="stabilizer noise strategy")
    p.add_argument("--schedule", default="quadratic", choices=sorted(SCHEDULES), help="smooth-sampling schedule")
    p.add_argument("--t0", type=int, default=25)
    p.add_argument("--guidance", type=float, default=1.15)
    p.add_argument("--sampler", default="ddpm", choices=["ddpm", "ddim"])
    p.add_argument("--steps", type=_positive(int), default=50, help="DDIM steps")
    p.add_argument("--seed", type=int, default=0)


# ----------------------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (exit status 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from .config import PRESETS
    from .train import RECIPES

    p = _Parser(prog="diffgesture-lite", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("demo", help="sample gestures for a synthetic test talk and write outputs/demo.*")
    d.add_argument("--out-dir", default="outputs")
    d.add_argument("--talk", type=int, default=0, help="index of the synthetic test talk")
    d.add_argument("--seconds", type=_positive(float), default=8.0, help="length of the talk")
    _add_sampling(d)
    d.set_defaults(func=cmd_demo)

    g = sub.add_parser("generate", help="gestures for an audio file, as a GIF or an .npz")
    g.add_argument("--audio", required=True, help="any audio file librosa reads")
    g.add_argument("--out", required=True, help="OUT.gif or OUT.npz")
    g.add_argument("--overwrite", action="store_true")
    _add_sampling(g)
    g.set_defaults(func=cmd_generate)

    e = sub.add_parser("evaluate", help="FGD / BC / Diversity / jitter on the synthetic test split")
    e.add_argument("--out", default="benchmarks/results/eval_tiny.json")
    e.add_argument("--readme", default=None, help="README to update between <!-- results --> markers")
    _add_sampling(e)
    e.set_defaults(func=cmd_evaluate)

    t = sub.add_parser("train", help="train a model on the synthetic talks")
    t.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    t.add_argument("--recipe", default=None, choices=sorted(RECIPES),
                   help="training recipe (default: course for the tiny preset, paper otherwise)")
    t.add_argument("--talks", type=_positive(int), default=None, help="training talks (default: the split's 48)")
    t.add_argument("--out", required=True, help="checkpoint folder to write")
    t.add_argument("--steps", type=_positive(int), default=6000)
    t.add_argument("--minutes", type=_positive(float), default=None, help="time budget (stops early)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--data-seed", type=int, default=0)
    t.add_argument("--batch-size", type=_positive(int), default=32)
    t.add_argument("--val-every", type=_positive(int), default=500)
    t.add_argument("--backbone", default="transformer", choices=["transformer", "gru", "conv"])
    t.add_argument("--context", default="100", help="audio/text/speaker as 0/1 digits (Table 2), default 100")
    t.add_argument("--overwrite", action="store_true")
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=cmd_train)

    a = sub.add_parser("train-ae", help="train the FGD pose auto-encoder")
    a.add_argument("--out", default="assets/pose_ae")
    a.add_argument("--skeleton", default="ted_gesture", choices=["ted_gesture", "ted_expressive"])
    a.add_argument("--steps", type=_positive(int), default=3000)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--data-seed", type=int, default=0)
    a.add_argument("--overwrite", action="store_true")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=cmd_train_ae)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        args.func(args)
    except (UsageError, FileNotFoundError, ValueError) as e:
        print(f"diffgesture-lite {args.command}: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
