"""The course's exercises and their checkers: ``check("05.1", answer)``.

Each notebook 01-08 ends with a section "Exercises": a task, a template to fill in (a function
whose body is ``raise NotImplementedError``) and a cell that checks it::

    from diffgesture_lite.course import check
    check("05.1", step_ramp)

A checker runs the answer on several inputs and seeds and compares what it does with the package
(or with the package's sampler run on the answer), within float round-off or within a few
standard errors of a Monte Carlo estimate. The inputs are chosen so that a plausible small mistake
moves the result far beyond the tolerance: a schedule with large betas beside the paper's, small
t as well as large, clip lengths and strides of every kind. ``check`` then

* prints a short confirmation and returns True when the answer is right;
* raises an AssertionError saying what was expected and what the answer gave when it is wrong;
* prints "not attempted yet" and returns False, without raising, while the answer still raises
  NotImplementedError (the template), so that the committed notebooks run top to bottom in CI.

An answer must compute what its exercise asks. While it runs, a call of the package's own version
of it (the exercise's ``refuses``: ``metrics.frechet_distance`` for 06.1, the attention module's
forward for 03.3, ...) or of any code of this module fails the check: "the exercise asks you to
compute the Frechet distance yourself, not to call metrics.frechet_distance". The calls are
watched with ``sys.setprofile`` (see :func:`_watched`), so a name imported before the check
(``from diffgesture_lite.metrics import frechet_distance``) is caught as well as an attribute; the
checkers' own references are built inside the checkers, out of an answer's reach.

An error the answer raises itself (a TypeError, say) reaches the student unchanged: it is theirs.
:data:`EXERCISES` is the registry (id, title, notebook, what it refuses, checker),
:func:`list_exercises` lists it. Worked solutions are kept outside the notebooks, in
``notebooks/solutions/exNN.py``. Checkers draw their random inputs from their own seeded
generators and leave torch's global RNG alone.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import inspect
import math
import numbers
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from .clip import AUDIO_LEN, FPS, N_POSES

__all__ = ["Exercise", "EXERCISES", "NOTEBOOKS", "check", "list_exercises", "get_exercise"]

NOTEBOOKS = {"01": "01_data_and_skeleton.ipynb", "02": "02_audio_encoder.ipynb", "03": "03_transformer.ipynb",
             "04": "04_ddpm.ipynb", "05": "05_stabilizer.ipynb", "06": "06_training_and_evaluation.ipynb",
             "07": "07_sampling_explorer.ipynb", "08": "08_ablations.ipynb"}


@dataclass(frozen=True)
class Exercise:
    """One exercise: ``id`` "NN.k" (notebook NN, k-th exercise), its title and notebook file.

    ``asks`` says what the answer must do itself ("compute the bone directions yourself");
    ``refuses`` names the package's functions (dotted paths, relative to the package unless they
    start with another top-level module) that do it for you and may not be called by an answer.
    """

    id: str
    title: str
    notebook: str
    asks: str
    refuses: tuple[str, ...] = ()
    checker: Callable = field(default=None, repr=False, compare=False)   # answer -> confirmation


EXERCISES: dict[str, Exercise] = {}


def _exercise(ex_id: str, title: str, asks: str, refuses: tuple[str, ...] = ()):
    def register(checker):
        EXERCISES[ex_id] = Exercise(ex_id, title, NOTEBOOKS[ex_id.split(".")[0]], asks, tuple(refuses), checker)
        return checker
    return register


def get_exercise(exercise_id: str) -> Exercise:
    """The registered exercise, or a ValueError that lists the valid ids."""
    if exercise_id not in EXERCISES:
        raise ValueError(f"unknown exercise {exercise_id!r}; the exercises are {', '.join(EXERCISES)}")
    return EXERCISES[exercise_id]


def list_exercises(notebook: str | None = None) -> list[Exercise]:
    """Every exercise in order, or those of one notebook (``"05"`` or its file name)."""
    out = list(EXERCISES.values())
    if notebook is not None:
        out = [e for e in out if notebook in (e.id.split(".")[0], e.notebook)]
    return out


def check(exercise_id: str, answer) -> bool:
    """Check an answer; True if right, False (and a note) if not attempted, AssertionError if wrong."""
    ex = get_exercise(exercise_id)
    name = f"{ex.id} · {ex.title}"
    if not callable(answer):
        raise AssertionError(f"{name}: expected your function, got {type(answer).__name__} {answer!r:.60}")
    try:
        note = ex.checker(_watched(answer, ex))
    except NotImplementedError:
        print(f"{name}: not attempted yet (the template still raises NotImplementedError). "
              "Fill it in and run this cell again.")
        return False
    except AssertionError as err:
        raise AssertionError(f"{name}: {err}") from None
    print(f"{name}: correct. {note}")
    return True


# ----------------------------------------------------------------------------------------------
# the answer computes it itself: calls of the package's version (or of this module) are refused
# ----------------------------------------------------------------------------------------------


def _resolve(path: str):
    """The object a dotted path names: ``"metrics.frechet_distance"`` in the package, else absolute
    (``"scipy.stats.spearmanr"``)."""
    parts = path.split(".")
    for prefix in (f"{__package__}.", ""):
        for k in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(prefix + ".".join(parts[:k]))
            except ImportError:
                continue
            for name in parts[k:]:
                obj = getattr(obj, name)
            return obj
    raise ImportError(f"cannot resolve {path!r}")


def _code_objects(obj) -> list:
    """The code objects that run when ``obj`` is called: a function's (its innermost, beneath any
    decorator), a property's getter, every method a class defines itself."""
    if isinstance(obj, property):
        return _code_objects(obj.fget)
    if isinstance(obj, (staticmethod, classmethod, types.MethodType)):
        return _code_objects(obj.__func__)
    if isinstance(obj, type):
        return [c for v in vars(obj).values() if callable(v) or isinstance(v, (property, staticmethod, classmethod))
                for c in _code_objects(v)]
    obj = inspect.unwrap(obj)
    return [obj.__code__] if hasattr(obj, "__code__") else []


@functools.cache
def _refused(paths: tuple[str, ...]) -> tuple[dict, dict]:
    """({code object: path}, {id of a builtin: path}) of the functions an exercise refuses."""
    codes, builtins = {}, {}
    for path in paths:
        obj = _resolve(path)
        found = _code_objects(obj)
        if found:
            codes.update(dict.fromkeys(found, path))
        elif isinstance(obj, types.BuiltinFunctionType):
            builtins[id(obj)] = path
        else:
            raise TypeError(f"{path}: cannot watch calls of a {type(obj).__name__}")
    return codes, builtins


_HANDED_OUT: set = set()     # code of this module that may run while an answer runs


def _handed_out(fn):
    """Mark a checker's callback that runs while the answer runs (a forward hook that counts the
    answer's denoiser calls): :func:`_watched` lets it through."""
    _HANDED_OUT.add(fn.__code__)
    return fn


def _watched(answer, ex: Exercise):
    """``answer``, run so that calling what ``ex`` refuses, or any code of this module, fails.

    A profile function (``sys.setprofile``, installed only while the answer runs and restored
    afterwards) sees every Python and builtin call made inside it. A refused one is noted and
    stopped (the profile function raises, which also removes it), and the answer fails with "the
    exercise asks you to ..., not to call ...", even if it caught that error and went on. The
    answer's own errors pass through unchanged.
    """
    codes, builtins = _refused(ex.refuses)

    def run(*args, **kwargs):
        called: list[str] = []

        def refusal():
            return AssertionError(f"the exercise asks you to {ex.asks}, not to call {', '.join(dict.fromkeys(called))}")

        def profile(frame, event, arg):
            if event == "call":
                code = frame.f_code
                if code in codes:
                    called.append(codes[code])
                elif code.co_filename == __file__ and code not in _HANDED_OUT:
                    called.append(f"the checker's own code ({__name__.rsplit('.', 1)[-1]}."
                                  f"{getattr(code, 'co_qualname', code.co_name)})")
                else:
                    return
            elif event == "c_call" and id(arg) in builtins:
                called.append(builtins[id(arg)])
            else:
                return
            raise refusal()

        before = sys.getprofile()
        sys.setprofile(profile)
        try:
            out = answer(*args, **kwargs)
        except BaseException:
            sys.setprofile(before)
            if called:
                raise refusal() from None
            raise
        sys.setprofile(before)
        if called:
            raise refusal()
        return out

    return functools.wraps(answer)(run)


# ----------------------------------------------------------------------------------------------
# comparing an answer with what was expected, in words
# ----------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _seeded(seed: int):
    """Build modules with seeded weights without touching the caller's global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def _tensor(x, what: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().to(torch.float64)
    if isinstance(x, (np.ndarray, numbers.Real, list, tuple)) and not isinstance(x, bool):
        try:
            return torch.as_tensor(np.asarray(x, dtype=np.float64))
        except (TypeError, ValueError):
            pass
    raise AssertionError(f"{what}: expected a tensor or an array of numbers, got {type(x).__name__}")


def _close(got, want, what: str, rtol: float = 1e-5, atol: float = 1e-6) -> None:
    g, w = _tensor(got, what), _tensor(want, what)
    if g.shape != w.shape:
        raise AssertionError(f"{what}: expected shape {tuple(w.shape)}, got {tuple(g.shape)}")
    if not torch.isfinite(g).all():
        raise AssertionError(f"{what}: your answer has NaN or infinite values")
    err, tol = (g - w).abs(), atol + rtol * w.abs()
    if (err > tol).any():
        k = int(torch.argmax(err - tol))
        at = f" at index {tuple(int(i) for i in np.unravel_index(k, tuple(w.shape)))}" if w.ndim else ""
        raise AssertionError(f"{what}: expected {w.flatten()[k].item():.6g}, got {g.flatten()[k].item():.6g}{at} "
                             f"(largest difference {err.max().item():.3g}; allowed {atol:g} + {rtol:g} |expected|)")


def _integer(got, want: int, what: str) -> None:
    ok = isinstance(got, numbers.Integral) or (isinstance(got, torch.Tensor) and got.numel() == 1
                                               and not got.is_floating_point())
    if not ok or isinstance(got, bool):
        raise AssertionError(f"{what}: expected an integer ({want}), got {type(got).__name__} {got!r:.40}")
    if int(got) != want:
        raise AssertionError(f"{what}: expected {want}, got {int(got)}")


def _pair(got, what: str) -> tuple:
    if not isinstance(got, (tuple, list)) or len(got) != 2:
        raise AssertionError(f"{what}: expected a pair (two values), got {type(got).__name__}")
    return tuple(got)


def _copy(x):
    """A copy of a tensor or array argument, so that an answer that changes its input changes only its own."""
    return x.clone() if isinstance(x, torch.Tensor) else x.copy() if isinstance(x, np.ndarray) else x


def _agree(answer, reference, cases: dict, compare=_close, **tol) -> None:
    """The answer agrees with the reference on every case: ``{what: arguments}``.

    The reference runs first (the answer may not call it), the answer on copies of the arguments;
    ``compare(got, want, what, **tol)`` is :func:`_close` or :func:`_integer`.
    """
    for what, args in cases.items():
        want = reference(*args)
        compare(answer(*map(_copy, args)), want, what, **tol)


@functools.lru_cache(maxsize=1)
def _test_talk():
    """One synthetic test talk cut into its 21 windows (~0.1 s; cached, never handed out)."""
    from .data import SyntheticCoSpeech

    return SyntheticCoSpeech("test", n_talks=1)


# ----------------------------------------------------------------------------------------------
# 01: data and skeleton
# ----------------------------------------------------------------------------------------------


@_exercise("01.1", "Bone directions from joint positions", "compute the bone directions yourself",
           refuses=("skeleton.joints_to_dirs",))
def _check_01_1(fn):
    from .skeleton import TED_EXPRESSIVE, TED_GESTURE, joints_to_dirs

    cases = {}
    for k, (sk, lead) in enumerate(((TED_GESTURE, (5,)), (TED_GESTURE, (2, 7)), (TED_EXPRESSIVE, (3,)))):
        joints = torch.randn(*lead, sk.n_joints, 3, generator=torch.Generator().manual_seed(k))
        cases[f"directions of {sk.name} joints of shape {tuple(joints.shape)}"] = (joints, sk)
    _agree(fn, joints_to_dirs, cases, rtol=1e-4, atol=1e-5)
    return "Walking the bones (dirs_to_joints) and reading them back (yours) undo each other."


@_exercise("01.2", "Mirror a pose, left to right", "mirror the pose yourself")
def _check_01_2(fn):
    from .data import make_talk
    from .skeleton import TED_GESTURE, dirs_to_joints, normalize_dirs

    sk = TED_GESTURE
    names = sk.joint_names
    swap = [names.index(n.replace("left_", "@").replace("right_", "left_").replace("@", "right_")) for n in names]
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    cases = [normalize_dirs(torch.randn(3, N_POSES, sk.pose_dim, generator=torch.Generator().manual_seed(k)), sk)
             for k in range(2)]
    cases.append(torch.from_numpy(make_talk(0, "test", seconds=3.0, with_audio=False).dirs))
    for dirs in cases:
        before = dirs.clone()
        got = fn(dirs)
        if not torch.equal(dirs, before):
            raise AssertionError("expected the poses you were given to stay as they were; your function changed "
                                 "them (return a new tensor instead)")
        got = _tensor(got, "the mirrored pose")
        if got.shape != dirs.shape:
            raise AssertionError(f"the mirrored pose: expected shape {tuple(dirs.shape)}, got {tuple(got.shape)}")
        want = dirs_to_joints(dirs.double(), sk)[..., swap, :] * flip     # x -> -x, left <-> right
        _close(dirs_to_joints(got, sk), want, "joint positions of your mirrored pose (x negated, left and right "
               "swapped)", atol=1e-5)
        _close(fn(got.to(dirs.dtype)), dirs, "your mirror applied twice", atol=1e-5)
    return "The mirrored skeleton is the original seen in a mirror, and mirroring twice gives it back."


@_exercise("01.3", "Cut a talk into training windows", "cut the windows yourself",
           refuses=("data.SyntheticCoSpeech", "data.make_talk"))
def _check_01_3(fn):
    from .data import SyntheticCoSpeech

    for seconds, stride in ((8.0, 10), (5.0, 7), (9.3, 30)):
        ds = SyntheticCoSpeech("test", n_talks=1, talk_seconds=seconds, stride=stride)
        talk = ds.talks[0]
        audio, poses = _pair(fn(talk.dirs.copy(), talk.audio.copy(), ds.mean_dir.clone(), stride), "your windows")
        what = f"a {seconds} s talk ({len(talk.dirs)} frames) cut with stride {stride}"
        _close(poses, ds.poses, f"pose windows of {what}", atol=1e-6)
        _close(audio, ds.audio, f"audio windows of {what}", atol=1e-7)
    return "Your windows are SyntheticCoSpeech's, poses and audio, for any talk length and stride."


# ----------------------------------------------------------------------------------------------
# 02: the audio encoder
# ----------------------------------------------------------------------------------------------


@_exercise("02.1", "The encoder's output length for any input length",
           "count the frames with the output-length formula yourself", refuses=("encoder.WavEncoder",))
def _check_02_1(fn):
    from .encoder import WavEncoder

    for k, L in enumerate((AUDIO_LEN, 16000, 21760, 50000, 4001)):
        with _seeded(k):
            enc = WavEncoder(audio_len=L).eval()
        with torch.no_grad():
            want = enc(torch.zeros(1, L)).shape[1]
        _integer(fn(L), want, f"frames out of WavEncoder for {L:,} samples")
    return "Four floor((L + 2p - k) / s) + 1 give WavEncoder's frame count for any clip length."


@_exercise("02.2", "Which samples one feature hears", "work the samples out from the kernels and strides yourself",
           refuses=("encoder.WavEncoder",))
def _check_02_2(fn):
    from .encoder import WavEncoder

    with _seeded(0):
        enc = WavEncoder().eval()
    audio = torch.randn(1, AUDIO_LEN, generator=torch.Generator().manual_seed(0))
    for i in (0, 1, 17, 25, 32, N_POSES - 1):
        x = audio.clone().requires_grad_(True)
        enc(x)[0, i].sum().backward()                      # which samples can change feature i?
        nz = torch.nonzero(x.grad[0]).squeeze(1)
        want = (int(nz[0]), int(nz[-1]))
        got = _pair(fn(i), f"samples heard by frame {i}")
        for g, w, end in zip(got, want, ("first", "last")):
            _integer(g, w, f"the {end} sample (0..{AUDIO_LEN - 1}) that output frame {i} depends on (measured by "
                     "backpropagating from it)")
    return "Measured by gradients: 3,025 samples per feature, 1,080 apart, clipped at the clip's ends."


@_exercise("02.3", "The padding for another clip length", "find the padding yourself",
           refuses=("encoder.WavEncoder",))
def _check_02_3(fn):
    strides = (5, 6, 6, 6)      # Table 1: every block has kernel 15; only the first pads (1600)

    def frames_out(n_samples: int, padding: int) -> int:
        """Output length of Table 1's four convolutions, measured with torch (one channel)."""
        x, w = torch.zeros(1, 1, n_samples), torch.zeros(1, 1, 15)
        for k, s in enumerate(strides):
            x = torch.nn.functional.conv1d(x, w, stride=s, padding=padding if k == 0 else 0)
        return x.shape[-1]

    for n_samples, n_frames in ((AUDIO_LEN, N_POSES), (21760, 34), (16000, 15), (48000, 45)):
        p = fn(n_samples, n_frames)
        what = f"{n_samples:,} samples -> {n_frames} frames"
        if not isinstance(p, numbers.Integral) or isinstance(p, bool) or p < 0:
            raise AssertionError(f"{what}: expected a padding (an integer >= 0), got {p!r:.40}")
        got = frames_out(n_samples, int(p))
        if got != n_frames:
            raise AssertionError(f"{what}: with padding {p} the four convolutions give {got} frames, expected {n_frames}")
        if p > 0 and frames_out(n_samples, int(p) - 1) == n_frames:
            raise AssertionError(f"{what}: padding {p} works, but so does {p - 1}: expected the smallest")
    return (f"Table 1's 36,267 -> 34 needs only {fn(AUDIO_LEN, N_POSES)}; the paper pads by 1,600 "
            "(the last question of the task asks why).")


# ----------------------------------------------------------------------------------------------
# 03: the transformer
# ----------------------------------------------------------------------------------------------


@_exercise("03.1", "Seed poses and the indicator channel", "build the seed block yourself",
           refuses=("model.DiffGesture.seed_channel",))
def _check_03_1(fn):
    from .model import DiffGesture

    cases = {}
    for k, (B, n_pre, C, N) in enumerate(((1, 4, 27, N_POSES), (3, 4, 27, N_POSES), (2, 2, 126, 20))):
        seed = torch.randn(B, n_pre, C, generator=torch.Generator().manual_seed(k))
        cases[f"seed channel of {B} clip(s), {n_pre} seed poses of {C} dims, {N} frames"] = (seed, N)

    def seed_channel(seed, n_poses):                 # DiffGesture.seed_channel for a config of these sizes
        cfg = types.SimpleNamespace(n_pre_poses=seed.shape[1], pose_dim=seed.shape[2], n_poses=n_poses)
        return DiffGesture.seed_channel(types.SimpleNamespace(cfg=cfg), seed)

    _agree(fn, seed_channel, cases, rtol=0, atol=0)
    return "Your block is DiffGesture.seed_channel: poses in the first frames, indicator 1 there, zeros after."


@_exercise("03.2", "Sinusoidal features of t", "compute the features yourself",
           refuses=("denoiser.sinusoidal_features",))
def _check_03_2(fn):
    from .denoiser import sinusoidal_features

    g = torch.Generator().manual_seed(0)
    cases = {f"sinusoidal features of width {dim}": (t, dim)
             for dim, t in ((64, torch.randint(0, 501, (8,), generator=g)), (16, torch.rand(5, generator=g) * 500),
                            (6, torch.tensor([0, 1, 2, 25, 500])))}
    _agree(fn, sinusoidal_features, cases, rtol=1e-4, atol=1e-4)
    return "Your features are denoiser.sinusoidal_features: what the course's time MLP reads."


@_exercise("03.3", "Multi-head self-attention by hand",
           "compute attention by hand from attn.qkv and attn.proj",
           refuses=("timm.models.vision_transformer.Attention.forward",
                    "torch.nn.functional.scaled_dot_product_attention",
                    "torch.nn.functional.multi_head_attention_forward"))
def _check_03_3(fn):
    from timm.models.vision_transformer import Block

    for k, (H, heads, N, bias) in enumerate(((64, 4, N_POSES, True), (32, 8, 10, False), (48, 3, N_POSES, True))):
        with _seeded(k):
            attn = Block(H, heads, qkv_bias=bias).attn.eval()
        x = torch.randn(2, N, H, generator=torch.Generator().manual_seed(k))
        with torch.no_grad():
            want = attn(x)
            got = fn(attn, x.clone())
        _close(got, want, f"attention output (hidden {H}, {heads} heads, {N} frames)", rtol=1e-4, atol=1e-5)
    return "Your attention is timm's: every frame's output mixes all frames, weighted by softmax(q k^T / sqrt(d))."


# ----------------------------------------------------------------------------------------------
# 04: DDPM
# ----------------------------------------------------------------------------------------------


@_exercise("04.1", "alpha_bar from the betas", "compute the cumulative product yourself",
           refuses=("diffusion.VarianceSchedule",))
def _check_04_1(fn):
    from .diffusion import VarianceSchedule

    cases = {f"alphabar_t, t = 0..{T}, for betas {b1:g}..{bT:g}": (T, b1, bT)
             for T, b1, bT in ((500, 1e-4, 0.02), (50, 1e-3, 0.05), (1000, 1e-4, 0.02), (8, 0.05, 0.6))}
    _agree(fn, lambda T, b1, bT: VarianceSchedule(T, b1, bT).alpha_bars, cases, rtol=1e-5, atol=1e-8)
    return "Your table is VarianceSchedule.alpha_bars, alphabar_0 = 1 included."


@_exercise("04.2", "The posterior q(x_{t-1} | x_t, x_0)",
           "derive the posterior yourself from betas, alphas and alpha_bars",
           refuses=("diffusion.p_sample", "diffusion.ddpm_sample", "diffusion.VarianceSchedule"))
def _check_04_2(fn):
    from .diffusion import VarianceSchedule, p_sample

    derived = ("sigmas", "sqrt_alpha_bars", "sqrt_one_minus_alpha_bars")    # what the answer derives

    def schedules(T, b1, bT):
        """(the whole schedule, the one handed to the answer): the package's betas with every table
        recomputed in float64, so that no float32 rounding blurs a mistake; the answer's has only
        betas, alphas and alpha_bars."""
        full, given = VarianceSchedule(T, b1, bT), VarianceSchedule(T, b1, bT)
        betas = full.betas.double()                       # float32 linspace, as the package's
        alphas = 1 - betas
        alpha_bars = torch.cumprod(alphas, 0)
        sigmas = torch.zeros_like(betas)
        sigmas[1:] = ((1 - alpha_bars[:-1]) / (1 - alpha_bars[1:]) * betas[1:]).sqrt()
        for name, v in dict(betas=betas, alphas=alphas, alpha_bars=alpha_bars, sigmas=sigmas,
                            sqrt_alpha_bars=alpha_bars.sqrt(), sqrt_one_minus_alpha_bars=(1 - alpha_bars).sqrt()).items():
            setattr(full, name, v)
            if name not in derived:
                setattr(given, name, v.clone())
        for name in derived:
            delattr(given, name)
        return full, given

    # the paper's schedule, and one with large betas: there sqrt(alphabar_t) in place of
    # sqrt(alphabar_{t-1}) moves the mean by percents, at the paper's by 5e-5 at t = 1 (float64 sees both)
    for (T, b1, bT), ts in (((500, 1e-4, 0.02), (1, 2, 3, 10, 250, 500)), ((10, 0.05, 0.5), (1, 2, 3, 5, 10))):
        full, given = schedules(T, b1, bT)
        for t in ts:
            g = torch.Generator().manual_seed(t)
            x0 = torch.randn(3, N_POSES, 27, generator=g, dtype=torch.float64)
            x_t = torch.randn(3, N_POSES, 27, generator=g, dtype=torch.float64)
            eps = (x_t - full.sqrt_alpha_bars[t] * x0) / full.sqrt_one_minus_alpha_bars[t]   # x_t = q_sample(x0, eps)
            want = p_sample(full, x_t, t, eps, None)
            where = f"at t = {t} of {T} steps (betas {b1:g}..{bT:g})"
            try:
                mean, var = _pair(fn(x0.clone(), x_t.clone(), t, given), f"the posterior {where}")
            except AttributeError as err:
                hidden = [n for n in derived if f"'{n}'" in str(err)]
                if not hidden:
                    raise
                raise AssertionError(f"{where}: the exercise asks you to derive the posterior from betas, alphas "
                                     f"and alpha_bars; this check hands you a schedule without {hidden[0]}") from None
            scale = float(torch.maximum(x0.abs(), x_t.abs()).max())
            _close(mean, want, f"posterior mean {where} (p_sample's mean for the true eps)", rtol=1e-6,
                   atol=1e-6 * scale)
            v = _tensor(var, f"posterior variance {where}")
            _close(v, torch.full_like(v, float(full.sigmas[t]) ** 2), f"posterior variance {where} (sigma_t^2)",
                   rtol=1e-6, atol=1e-12)
    return "Mean and variance are p_sample's: the reverse step is this posterior with x0 estimated."


@_exercise("04.3", "The exact denoiser of Gaussian data", "write the denoiser yourself")
def _check_04_3(fn):
    from .diffusion import VarianceSchedule, ddpm_sample

    def exact(x_t, t, s, schedule):
        # x_t = a x0 + b eps, x0 ~ N(0, s^2): E[eps | x_t] = Cov(eps, x_t) / Var(x_t) x_t = b / (a^2 s^2 + b^2) x_t
        ab = schedule.alpha_bars[t].double()
        return (1 - ab).sqrt() / (ab * s * s + 1 - ab) * x_t.double()

    for sch, ts in ((VarianceSchedule(500), (1, 2, 25, 100, 500)), (VarianceSchedule(10, 0.05, 0.5), (1, 2, 5, 10))):
        for s in (0.2, 1.0, 3.0):
            for t in ts:
                ab = float(sch.alpha_bars[t])
                x_t = torch.randn(4, N_POSES, 3, generator=torch.Generator().manual_seed(t)) * math.sqrt(ab * s * s + 1 - ab)
                _close(fn(x_t.clone(), t, s, sch), exact(x_t, t, s, sch),
                       f"E[eps | x_t] at t = {t} of {sch.num_steps} steps for data std {s}", rtol=1e-4, atol=1e-6)
    sch = VarianceSchedule(500)
    x = ddpm_sample(lambda x, t: fn(x, t, 0.2, sch), sch, (64, N_POSES, 4), "naive",
                    generator=torch.Generator().manual_seed(0))
    ratio = float(_tensor(x, "DDPM samples").std()) / 0.2
    if not 0.9 < ratio < 1.1:   # measured 0.97 (500 discrete steps are close to exact, not exact)
        raise AssertionError(f"DDPM-500 with your eps draws samples of std {0.2 * ratio:.3f}, expected about 0.2")
    return (f"Plain DDPM with it samples the data: std {0.2 * ratio:.3f} for data std 0.2 (an exact denoiser "
            "needs no stabilizer; exercise 05.4 builds on this).")


# ----------------------------------------------------------------------------------------------
# 05: the stabilizer
# ----------------------------------------------------------------------------------------------


@_exercise("05.1", "Thresholding as a smooth ramp", "write the ramp yourself",
           refuses=("stabilizer._step", "stabilizer.NoiseStrategy", "stabilizer.Thresholding", "stabilizer.Smooth",
                    "stabilizer.make_strategy"))
def _check_05_1(fn):
    from .stabilizer import Smooth, Thresholding

    for t0 in (1, 10, 25, 100, 500):
        thr = Thresholding(t0, 500)
        try:
            smooth = Smooth(fn, t0, 500)
        except ValueError as err:
            raise AssertionError(f"Smooth(your_ramp, t0={t0}) refused your ramp: {err}") from None
        bad = np.nonzero(smooth.correlation() != thr.correlation())[0]
        if len(bad):
            t = int(bad[0])
            raise AssertionError(f"with t0 = {t0}, at t = {t}: expected sigma_a1 = {thr.sigma_a1(t):g} "
                                 f"(thresholding's), got {smooth.sigma_a1(t):g}")
        for t in {max(1, t0 - 1), t0, min(500, t0 + 1)}:
            a = smooth.sample((2, N_POSES, 3), t, generator=torch.Generator().manual_seed(t))
            b = thr.sample((2, N_POSES, 3), t, generator=torch.Generator().manual_seed(t))
            if not torch.equal(a, b):
                raise AssertionError(f"with t0 = {t0}, at t = {t}: expected thresholding's noise from the same "
                                     "generator, got different numbers")
    return "Smooth(your ramp) is Thresholding bit for bit, noise included, at every t0."


@_exercise("05.2", "Property 1 for vectors", "draw the shared and the per-frame parts yourself",
           refuses=("stabilizer.NoiseStrategy.sample", "stabilizer.property1_check"))
def _check_05_2(fn):
    n, C, K_SE = 20000, 3, 5.0
    for k, s1 in enumerate((0.0, 0.6, 0.95, 1.0)):
        A = torch.randn(C, C, generator=torch.Generator().manual_seed(k), dtype=torch.float64)
        cov = A @ A.T / C + 0.5 * torch.eye(C, dtype=torch.float64)          # a random covariance
        z = fn((n, 3, C), s1, cov.clone(), torch.Generator().manual_seed(100 + k))
        z = _tensor(z, f"your noise for sigma_a1 = {s1}")
        if z.shape != (n, 3, C):
            raise AssertionError(f"expected noise of shape {(n, 3, C)}, got {tuple(z.shape)}")
        again = _tensor(fn((n, 3, C), s1, cov.clone(), torch.Generator().manual_seed(100 + k)), "noise")
        if not torch.equal(z, again):
            raise AssertionError("expected the same noise from the same generator seed, got different numbers "
                                 "(draw with generator=generator)")
        for i, j in ((0, 0), (2, 2), (0, 1)):
            want = cov if i == j else s1 ** 2 * cov
            S = z[:, i].T @ z[:, j] / n                                         # E[z_i z_j^T], mean 0
            se = ((torch.diag(cov)[:, None] * torch.diag(cov)[None] + want ** 2) / n).sqrt()
            dev = ((S - want).abs() / se)
            if dev.max() > K_SE:
                a, b = np.unravel_index(int(dev.argmax()), (C, C))
                kind = f"covariance of frame {i}" if i == j else f"cross-covariance of frames {i} and {j}"
                raise AssertionError(f"sigma_a1 = {s1}: {kind}, entry ({a}, {b}): expected {want[a, b]:.3f} "
                                     f"(= {'Sigma' if i == j else 'sigma_a1^2 Sigma'}), measured {S[a, b]:.3f} on "
                                     f"your {n} clips ({dev.max():.1f} standard errors off)")
        m_dev = (z[:, 0].mean(0).abs() / (torch.diag(cov) / n).sqrt()).max()
        if m_dev > K_SE:
            raise AssertionError(f"sigma_a1 = {s1}: expected mean 0, got a mean {m_dev:.1f} standard errors away")
    return "Every frame is N(0, Sigma) whatever sigma_a1, and two frames share sigma_a1^2 Sigma."


@_exercise("05.3", "Shared noise and frame differences", "derive the variance yourself")
def _check_05_3(fn):
    from .stabilizer import Smooth

    for s1 in (0.0, 0.3, 0.8, 1.0):
        for order in (1, 2, 3):
            want = math.comb(2 * order, order) * (1 - s1 ** 2)
            _close(fn(s1, order), want, f"Var of the order-{order} frame difference for sigma_a1 = {s1}",
                   rtol=1e-6, atol=1e-9)
    smooth, n_clips = Smooth("quadratic", 25, 500), 4000
    for t in (2, 12, 30):
        z = smooth.sample((n_clips, N_POSES, 8), t, generator=torch.Generator().manual_seed(t)).double()
        for order in (1, 2):
            d = z[:, : order + 1].diff(n=order, dim=1)                # one difference per clip and channel
            measured, pred = float(d.pow(2).mean()), float(fn(smooth.sigma_a1(t), order))
            se = pred * math.sqrt(2 / d.numel()) + 1e-12
            if abs(measured - pred) > 5 * se:
                raise AssertionError(f"on Smooth's noise at t = {t}: expected the order-{order} difference's "
                                     f"variance, measured {measured:.4f}; your prediction is {pred:.4f}")
    return "Var of the k-th difference is C(2k, k) sigma_a2^2: the shared part cancels, so it cannot add jitter."


@_exercise("05.4", "Predict the jitter from t0", "predict the variance yourself, by a loop over t",
           refuses=("diffusion.ddpm_sample", "diffusion.ddim_sample"))
def _check_05_4(fn):
    from .diffusion import VarianceSchedule, ddpm_sample
    from .stabilizer import Thresholding

    def chain_diff_var(schedule, t0: int, s: float) -> float:
        """Var of x_0[i+1] - x_0[i] after DDPM-T with thresholding t0 and the exact Gaussian denoiser."""
        ab, al, be, sg = (getattr(schedule, n).double().tolist() for n in ("alpha_bars", "alphas", "betas", "sigmas"))
        V = 2.0                                                  # x_T ~ N(0, I): Var(x_T[i+1] - x_T[i])
        for t in range(schedule.num_steps, 0, -1):
            a = (1 - be[t] / (ab[t] * s * s + 1 - ab[t])) / math.sqrt(al[t])   # x_{t-1} = a x_t + sigma_t z
            V = a * a * V + (0.0 if t == 1 or t <= t0 else 2 * sg[t] ** 2)   # shared noise cancels
        return V

    # answers in float32 agree to 1e-5; sharing from t0 + 1, beta_t for sigma_t^2, x_T's difference
    # of variance 1 or one step's t off move at least one of these cases by 1e-2 or more
    for sch, t0s in ((VarianceSchedule(500), (0, 10, 25, 100, 250)), (VarianceSchedule(50, 1e-3, 0.2), (0, 5, 10, 25))):
        for s in (0.2, 1.0):
            for t0 in t0s:
                _close(fn(t0, s, sch), chain_diff_var(sch, t0, s), f"Var of a frame difference of x_0 for t0 = {t0}, "
                       f"data std {s}, {sch.num_steps} steps", rtol=1e-4, atol=1e-9)
    sch = VarianceSchedule(500)
    ab = sch.alpha_bars

    def exact_eps(x, t):                                         # exercise 04.3's, for data std 0.2
        return (1 - ab[t]).sqrt() * x / (ab[t] * 0.04 + 1 - ab[t])

    measured = {}
    for t0 in (0, 100):
        x = ddpm_sample(exact_eps, sch, (256, N_POSES, 4), Thresholding(t0, 500),
                        generator=torch.Generator().manual_seed(t0)).double()
        d = x[:, 1::2] - x[:, 0::2]                                # disjoint pairs: independent differences
        v, pred = float(d.var()), float(fn(t0, 0.2, sch))
        if abs(v - pred) > 5 * pred * math.sqrt(2 / d.numel()):
            raise AssertionError(f"t0 = {t0}: expected what the package's DDPM-500 chain gives, {v:.4f}; your "
                                 f"prediction is {pred:.4f}")
        measured[t0] = v
    return (f"The chain agrees: with the exact denoiser of data std 0.2, thresholding at t0 = 100 cuts the "
            f"frame-difference variance from {measured[0]:.4f} to {measured[100]:.4f}, the data's being 0.08: "
            "below the data, a bias.")


# ----------------------------------------------------------------------------------------------
# 06: training and evaluation
# ----------------------------------------------------------------------------------------------


@_exercise("06.1", "FGD between two diagonal Gaussians", "compute the Frechet distance yourself",
           refuses=("metrics.frechet_distance", "metrics.fgd"))
def _check_06_1(fn):
    from .metrics import frechet_distance

    rng = np.random.default_rng(0)
    cases = {}
    for d in (1, 4, 16):
        mu1, mu2 = rng.normal(size=d), rng.normal(size=d)
        v1, v2 = rng.uniform(0.1, 2.0, d), rng.uniform(0.1, 2.0, d)
        for k, (a, b) in enumerate((((mu1, v1), (mu2, v2)), ((mu1, v1), (mu1, v1)), ((mu1, v1), (mu1, v2)))):
            cases[f"Frechet distance of two {d}-D diagonal Gaussians (pair {k + 1})"] = (*a, *b)
    _agree(fn, lambda mu1, v1, mu2, v2: frechet_distance(mu1, np.diag(v1), mu2, np.diag(v2)), cases,
           rtol=1e-6, atol=1e-8)
    return "No matrix square root needed when the covariances are diagonal (they commute)."


def _windows_with_a_still_clip():
    """The test talk's 21 windows as unit directions, plus one frozen clip (no motion beats)."""
    from .metrics import mean_angle_change

    ds = _test_talk()
    dirs = ds.dirs(ds.poses).numpy()                                   # (21, 34, 27)
    dirs = np.concatenate([dirs, np.repeat(dirs[:1, :1], N_POSES, axis=1)])
    return dirs, mean_angle_change(dirs[:-1])


@_exercise("06.2", "Beat consistency from beat times", "compute BC from the beat times yourself",
           refuses=("metrics.beat_consistency",))
def _check_06_2(fn):
    from .metrics import beat_consistency, motion_beats

    dirs, mean_change = _windows_with_a_still_clip()
    mb = motion_beats(dirs, mean_change)
    for seed, sigma in ((0, 0.1), (1, 0.1), (2, 0.2)):
        rng = np.random.default_rng(seed)
        onsets = [np.sort(rng.uniform(0, N_POSES / FPS, rng.integers(0, 6))) for _ in dirs]
        onsets[0], onsets[-1] = np.zeros(0), np.array([0.5, 1.2])     # a clip without onsets; the still clip
        want = beat_consistency(dirs, mean_change, onsets=onsets, sigma=sigma)
        got = fn([o.copy() for o in onsets], [m.copy() for m in mb], sigma=sigma)
        _close(got, want, f"BC of {len(dirs)} clips ({sum(map(len, onsets))} audio beats, sigma {sigma})",
               rtol=1e-9, atol=1e-12)
    return "Your BC is metrics.beat_consistency: a mean over audio beats, clips without motion beats skipped."


def _random_onsets(rng, k: int) -> np.ndarray:
    while True:
        o = np.sort(rng.uniform(0.3, 2.0, k))
        if np.all(np.diff(o) >= 0.4):
            return o


@_exercise("06.3", "A motion that hits the beats", "build the motion yourself",
           refuses=("data.performed_at", "data.performed_by"))
def _check_06_3(fn):
    from .metrics import beat_consistency, motion_beats
    from .skeleton import TED_GESTURE

    _, mean_change = _windows_with_a_still_clip()
    rng = np.random.default_rng(0)
    scores = []
    for k in (2, 3, 4):
        onsets = _random_onsets(rng, k)
        d = _tensor(fn(onsets.copy()), "your motion").numpy()
        what = f"for onsets {np.round(onsets, 2).tolist()} s"
        if d.shape != (N_POSES, TED_GESTURE.pose_dim) or not np.isfinite(d).all():
            raise AssertionError(f"{what}: expected finite direction vectors of shape (34, 27), got {d.shape}")
        norms = np.linalg.norm(d.reshape(N_POSES, TED_GESTURE.n_bones, 3), axis=-1)
        if np.abs(norms - 1).max() > 1e-3:
            raise AssertionError(f"{what}: expected unit bone directions, got norms {norms.min():.3f}..{norms.max():.3f}")
        beats = motion_beats(d[None], mean_change)[0]
        if len(beats) == 0:
            raise AssertionError(f"{what}: expected a motion beat on each onset, your motion has none (no dip in "
                                 "the arms' angle change)")
        if len(beats) > k + 1:
            raise AssertionError(f"{what}: expected at most {k + 1} motion beats for {k} onsets (a tremble scores BC "
                                 f"too), got {len(beats)}")
        bc = beat_consistency(d[None], mean_change, onsets=[onsets])
        if bc < 0.7:
            raise AssertionError(f"{what}: BC {bc:.2f}, expected at least 0.7 (your motion beats at "
                                 f"{np.round(beats, 2).tolist()} s)")
        scores.append(bc)
    return f"BC {', '.join(f'{s:.2f}' for s in scores)} with no more motion beats than onsets (plus one)."


# ----------------------------------------------------------------------------------------------
# 07: sampling
# ----------------------------------------------------------------------------------------------


@_exercise("07.1", "How many noisy steps fall below t0", "count the steps yourself",
           refuses=("sampling.SamplingConfig.noise_steps",))
def _check_07_1(fn):
    from .sampling import SamplingConfig

    def below(t0, sampler, steps, eta):
        return sum(1 for t in SamplingConfig(sampler=sampler, ddim_steps=steps, eta=eta).noise_steps(500) if t < t0)

    cases = {}
    for t0, sampler, steps, eta in ((25, "ddim", 50, 1.0), (25, "ddpm", 50, 0.0), (100, "ddim", 50, 1.0),
                                    (10, "ddim", 50, 1.0), (25, "ddim", 50, 0.0), (25, "ddim", 200, 1.0),
                                    (300, "ddim", 7, 0.5)):
        desc = "DDPM-500" if sampler == "ddpm" else f"DDIM-{steps} (eta {eta:g})"
        cases[f"{desc}: steps with t < t0 = {t0} that draw noise"] = (t0, sampler, steps, eta)
    _agree(fn, below, cases, compare=_integer)
    return "DDPM-500 shares noise at 23 steps below t0 = 25, DDIM-50 at 2, deterministic DDIM at none."


@_exercise("07.2", "Classifier-free guidance in one batched forward", "mix the two predictions yourself",
           refuses=("model.DiffGesture.guided_eps_fn", "model.DiffGesture.sample"))
def _check_07_2(fn):
    from .checkpoint import load_model

    model = load_model()                                               # a fresh copy: it is handed to you
    b = _test_talk().batch(torch.tensor([0, 7, 14]))
    with torch.no_grad():
        ctx = model.context(model.normalize(b["poses"][:, :4]), b["audio"])   # (3, 34, 60)
    calls = []
    hook = model.denoiser.register_forward_hook(_handed_out(lambda m, args, out: calls.append(out.shape[0])))
    try:
        for t, s in ((500, 1.15), (250, 2.0), (25, 3.0), (1, 0.0), (10, 1.0), (100, 0.5)):
            x = torch.randn(3, N_POSES, 27, generator=torch.Generator().manual_seed(t))
            with torch.no_grad():
                want = model.guided_eps_fn(ctx, s)(x, t)
                calls.clear()
                got = fn(model, x.clone(), t, ctx.clone(), s)
            # at small t, eps = (x_t - sqrt(ab) x0_hat) / sqrt(1 - ab) magnifies the float32 rounding of a
            # batch of 2B against one of B a hundredfold: the tolerance follows the scale of eps
            _close(got, want, f"guided eps at t = {t}, s = {s}", rtol=1e-4,
                   atol=1e-5 * float(model.schedule.sqrt_one_minus_alpha_bars[t]) ** -1)
            if len(calls) != 1:
                raise AssertionError(f"at t = {t}, s = {s}: your function ran the denoiser {len(calls)} times "
                                     f"(batches {calls}); expected one batched forward")
    finally:
        hook.remove()
    return "Your guidance is DiffGesture.guided_eps_fn, with one forward per step."


@_exercise("07.3", "One DDIM step", "write the step yourself", refuses=("diffusion.ddim_sample",))
def _check_07_3(fn):
    from .diffusion import VarianceSchedule, ddim_sample, ddim_timesteps

    sch = VarianceSchedule(500)
    ab = sch.alpha_bars

    def eps_fn(x, t):                                                   # any denoiser will do
        return torch.tanh(x) * (1 - ab[t]).sqrt() + 0.1 * x

    shape = (4, N_POSES, 5)
    for seed, (steps, eta) in enumerate(((10, 0.0), (50, 1.0), (25, 0.5))):
        x = torch.randn(shape, generator=torch.Generator().manual_seed(seed))
        _, traj = ddim_sample(eps_fn, sch, shape, steps=steps, eta=eta, strategy="naive", x_T=x,
                              generator=torch.Generator().manual_seed(10 + seed), return_trajectory=True)
        want = traj.flip(0)                                             # x_T, then after each step, ..., x_0
        g, ts = torch.Generator().manual_seed(10 + seed), ddim_timesteps(500, steps)
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else 0
            z = torch.randn(shape, generator=g) if eta > 0 and t_prev > 0 else torch.zeros(shape)
            x = fn(x, eps_fn(x, t), ab[t], ab[t_prev], eta, z)
            _close(x, want[i + 1], f"DDIM-{steps} (eta {eta:g}), step {i + 1}: x at t = {t_prev} from t = {t}",
                   rtol=1e-4, atol=1e-5)
            x = _tensor(x, "x").float()
    return "Your step reproduces ddim_sample's chain, deterministic (eta 0) and stochastic."


# ----------------------------------------------------------------------------------------------
# 08: ablations
# ----------------------------------------------------------------------------------------------


@_exercise("08.1", "The context width of each Table 2 setting", "add up the widths yourself",
           refuses=("config.ModelConfig.context_dim",))
def _check_08_1(fn):
    from .config import ModelConfig, context_flags

    def width(code, pose_dim, audio_dim, text_dim, speaker_dim):
        skeleton = {27: "ted_gesture", 126: "ted_expressive"}[pose_dim]
        return ModelConfig(skeleton=skeleton, pose_dim=pose_dim, audio_dim=audio_dim, text_dim=text_dim,
                           speaker_dim=speaker_dim, **context_flags(code)).context_dim

    cases = {f"context width of {code} (pose {p}, audio {a}, text {t}, speaker {s})": (code, p, a, t, s)
             for code in ("000", "001", "010", "100", "011", "101", "110", "111")
             for p, a, t, s in ((27, 32, 32, 16), (126, 32, 8, 4))}   # audio: always Table 1's 32
    _agree(fn, width, cases, compare=_integer)
    return "Seed poses and the indicator are always there; each modality adds its own width."


@_exercise("08.2", "Spearman's rank correlation", "rank the lists and correlate the ranks yourself",
           refuses=("scipy.stats.spearmanr", "scipy.stats.rankdata"))
def _check_08_2(fn):
    from scipy.stats import spearmanr

    from .ablations import CONTEXTS, PAPER_TABLE2, load_results

    rng = np.random.default_rng(0)
    res = load_results()
    cases = {"Table 2's FGD, paper vs ours": ([PAPER_TABLE2[c][0] for c in CONTEXTS],
                                             [res[f"transformer-{c}"]["metrics"]["FGD"] for c in CONTEXTS]),
             "12 random pairs": (rng.normal(size=12), rng.normal(size=12)),
             "15 integers with ties": (rng.integers(0, 5, 15).astype(float), rng.integers(0, 4, 15).astype(float)),
             "a reversed order": (np.arange(6.0), np.arange(6.0)[::-1] ** 2)}
    cases = {f"Spearman's rho for {what}": (np.asarray(a, float), np.asarray(b, float)) for what, (a, b) in cases.items()}
    _agree(fn, lambda a, b: spearmanr(a, b).statistic, cases, rtol=1e-9, atol=1e-12)
    return "Your rho is scipy's, ties (average ranks) included."


@_exercise("08.3", "Ablate the indicator channel", "compute the two losses yourself")
def _check_08_3(fn):
    from .checkpoint import load_model
    from .diffusion import q_sample

    def losses(model, batch, t: int, generator) -> tuple[float, float]:
        n_pre, C = model.cfg.n_pre_poses, model.cfg.pose_dim
        with torch.no_grad():
            x0 = model.normalize(batch["poses"])
            eps = torch.randn(x0.shape, generator=generator)
            tt = torch.full((len(x0),), t)
            x_t = q_sample(model.schedule, x0, tt, eps)
            ctx = model.context(x0[:, :n_pre], batch["audio"])
            off = ctx.clone()
            off[..., C] = 0.0                                     # the indicator channel
            return tuple(float(((model.eps(x_t, tt, c) - eps) ** 2).mean()) for c in (ctx, off))

    model, ds = load_model(), _test_talk()
    batch = ds.batch(torch.arange(len(ds)))
    effect = {}
    for t in (10, 100):
        want = losses(model, batch, t, torch.Generator().manual_seed(t))
        got = _pair(fn(model, {k: v.clone() for k, v in batch.items()}, t, torch.Generator().manual_seed(t)),
                    f"losses at t = {t}")
        _close(torch.tensor([float(g) for g in got]), torch.tensor(want),
               f"(eps MSE with the indicator, without it) at t = {t}", rtol=1e-4, atol=1e-7)
        effect[t] = want
    return ("Zeroing the indicator moves the shipped model's eps error from "
            + ", ".join(f"{a:.4f} to {b:.4f} at t = {t}" for t, (a, b) in effect.items()) + ".")
