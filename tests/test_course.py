"""The course's exercises: every worked solution passes its checker, a plausible wrong answer
fails it with an AssertionError, the template (NotImplementedError) is reported as not attempted
without raising, and every registered exercise sits at the end of its notebook, tagged, with a
solution in notebooks/solutions/."""

import contextlib
import functools
import importlib.util
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from diffgesture_lite.course import EXERCISES, NOTEBOOKS, check, get_exercise, list_exercises

ROOT = Path(__file__).resolve().parents[1]
SOLUTIONS = ROOT / "notebooks" / "solutions"
IDS = list(EXERCISES)


@functools.cache
def _solution_module(nb: str):
    spec = importlib.util.spec_from_file_location(f"course_solutions_ex{nb}", SOLUTIONS / f"ex{nb}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _solution(ex_id: str):
    nb, k = ex_id.split(".")
    return getattr(_solution_module(nb), f"ex{nb}_{k}")


# ----------------------------------------------------------------------------------------------
# one plausible mistake per exercise
# ----------------------------------------------------------------------------------------------


def _bones(sk):
    return [p for p, _, _ in sk.bones], [c for _, c, _ in sk.bones]


def _not_normalised(joints, sk):                            # 01.1: bone vectors, not directions
    parents, children = _bones(sk)
    v = joints[..., children, :] - joints[..., parents, :]
    return v.reshape(*v.shape[:-2], 3 * sk.n_bones)


def _x_flipped_only(dirs):                                  # 01.2: the arms not swapped
    v = dirs.reshape(*dirs.shape[:-1], 9, 3) * torch.tensor([-1.0, 1.0, 1.0], dtype=dirs.dtype)
    return v.reshape(dirs.shape)


def _no_mean_subtracted(dirs, audio, mean_dir, stride):     # 01.3
    audio_w, poses = _solution("01.3")(dirs, audio, mean_dir, stride)
    return audio_w, poses + mean_dir


def _no_padding(L):                                         # 02.1: Table 1's padding forgotten
    for s in (5, 6, 6, 6):
        L = (L - 15) // s + 1
    return L


def _unclipped(i):                                          # 02.2: the padding counted as samples
    return 1080 * i - 1600, 1080 * i - 1600 + 3024


def _seed_indicator_everywhere(seed_poses, n_poses):        # 03.1
    ch = _solution("03.1")(seed_poses, n_poses)
    ch[..., -1] = 1.0
    return ch


def _cos_first(t, dim):                                     # 03.2: sin and cos halves swapped
    f = _solution("03.2")(t, dim)
    return torch.cat([f[:, dim // 2:], f[:, : dim // 2]], 1)


def _unscaled_attention(attn, x):                           # 03.3: softmax(q k^T) without 1 / sqrt(d)
    B, N, H = x.shape
    h = attn.num_heads
    q, k, v = attn.qkv(x).reshape(B, N, 3, h, H // h).permute(2, 0, 3, 1, 4)
    return attn.proj(((q @ k.transpose(-2, -1)).softmax(-1) @ v).transpose(1, 2).reshape(B, N, H))


def _beta_as_variance(x0, x_t, t, schedule):                # 04.2: DDPM's other choice, sigma^2 = beta_t
    mean, _ = _solution("04.2")(x0, x_t, t, schedule)
    return mean, schedule.betas[t]


def _unit_data(x_t, t, data_std, schedule):                 # 04.3: the data's std ignored
    return _solution("04.3")(x_t, t, 1.0, schedule)


def _sum_to_one(shape, sigma_a1, cov, generator):           # 05.2: sigma_a1 + sigma_a2 = 1
    B, N, C = shape
    L = torch.linalg.cholesky(cov)
    u = torch.randn(B, 1, C, generator=generator, dtype=cov.dtype)
    xi = torch.randn(B, N, C, generator=generator, dtype=cov.dtype)
    return (sigma_a1 * u + (1 - sigma_a1) * xi) @ L.T


def _naive_for_every_t0(t0, data_std, schedule):            # 05.4: the shared noise's effect forgotten
    return _solution("05.4")(0, data_std, schedule)


def _mean_of_clip_means(audio_beats, motion_beats, sigma=0.1):   # 06.2: every clip weighted alike
    scores = [float(np.exp(-np.abs(a[:, None] - m[None]).min(1) ** 2 / (2 * sigma ** 2)).mean())
              for a, m in zip(audio_beats, motion_beats) if len(a) and len(m)]
    return float(np.mean(scores))


def _tremble(onsets):                                       # 06.3: noise scores BC, but beats everywhere
    from diffgesture_lite.data import train_mean_dir
    from diffgesture_lite.skeleton import normalize_dirs

    g = torch.Generator().manual_seed(0)
    return normalize_dirs(train_mean_dir() + 0.05 * torch.randn(34, 27, generator=g))


def _two_forwards(model, x, t, context, s):                 # 07.2: right numbers, two denoiser calls
    tt = torch.full((x.shape[0],), t)
    e_c, e_u = model.eps(x, tt, context), model.eps(x, tt, model.null(x.shape[0]))
    return e_u + s * (e_c - e_u)


def _no_fresh_noise(x_t, eps, ab_t, ab_prev, eta, z):       # 07.3: sigma z forgotten
    return _solution("07.3")(x_t, eps, ab_t, ab_prev, eta, torch.zeros_like(z))


def _wrong_channel(model, batch, t, generator):             # 08.3: the last pose dimension zeroed
    from diffgesture_lite.diffusion import q_sample

    with torch.no_grad():
        x0 = model.normalize(batch["poses"])
        eps = torch.randn(x0.shape, generator=generator)
        tt = torch.full((len(x0),), t)
        x_t = q_sample(model.schedule, x0, tt, eps)
        ctx = model.context(x0[:, :4], batch["audio"])
        off = ctx.clone()
        off[..., model.cfg.pose_dim - 1] = 0.0
        return tuple(float(((model.eps(x_t, tt, c) - eps) ** 2).mean()) for c in (ctx, off))


WRONG = {
    "01.1": _not_normalised,
    "01.2": _x_flipped_only,
    "01.3": _no_mean_subtracted,
    "02.1": _no_padding,
    "02.2": _unclipped,
    "02.3": lambda n_samples, n_frames: 1600,               # the paper's padding, whatever the clip
    "03.1": _seed_indicator_everywhere,
    "03.2": _cos_first,
    "03.3": _unscaled_attention,
    "04.1": lambda T, b1, bT: torch.cumprod(1 - torch.linspace(b1, bT, T, dtype=torch.float64), 0),  # no alphabar_0
    "04.2": _beta_as_variance,
    "04.3": _unit_data,
    "05.1": lambda t, t0: 1.0 if t < t0 else 0.0,          # t = t0 on the wrong side
    "05.2": _sum_to_one,
    "05.3": lambda sigma_a1, order: 2 ** order * (1 - sigma_a1 ** 2),
    "05.4": _naive_for_every_t0,
    "06.1": lambda mu1, v1, mu2, v2: float(((mu1 - mu2) ** 2).sum() + ((v1 - v2) ** 2).sum()),  # no square roots
    "06.2": _mean_of_clip_means,
    "06.3": _tremble,
    "07.1": lambda t0, sampler, steps, eta: _solution("07.1")(t0 + 1, sampler, steps, eta),  # t <= t0
    "07.2": _two_forwards,
    "07.3": _no_fresh_noise,
    "08.1": lambda code, pose_dim, a=32, t=32, s=16: _solution("08.1")(code, pose_dim, a, t, s) - 1,  # no indicator
    "08.2": lambda a, b: float(np.corrcoef(a, b)[0, 1]),     # Pearson of the values, not of the ranks
    "08.3": _wrong_channel,
}


def _template(*args, **kwargs):
    raise NotImplementedError


# ----------------------------------------------------------------------------------------------
# the checkers
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ex_id", IDS)
def test_solution_passes(ex_id, capsys):
    assert check(ex_id, _solution(ex_id)) is True
    out = capsys.readouterr().out
    assert out.startswith(ex_id) and "correct" in out


@pytest.mark.parametrize("ex_id", IDS)
def test_wrong_answer_fails(ex_id):
    with pytest.raises(AssertionError) as err:
        check(ex_id, WRONG[ex_id])
    msg = str(err.value)
    assert msg.startswith(f"{ex_id} · {EXERCISES[ex_id].title}: ")
    assert "expected" in msg or "allowed" in msg, msg          # says what was wanted


@pytest.mark.parametrize("ex_id", IDS)
def test_template_is_not_attempted(ex_id, capsys):
    assert check(ex_id, _template) is False
    assert "not attempted yet" in capsys.readouterr().out


def test_every_exercise_has_a_wrong_answer():
    assert set(WRONG) == set(EXERCISES)


def test_an_error_of_the_answer_reaches_the_student():
    def typo(*args):
        return undefined_name  # noqa: F821

    with pytest.raises(NameError):
        check("05.1", typo)


def test_bad_ids_and_answers_are_refused():
    with pytest.raises(ValueError, match="05.1.*05.4"):
        check("5.1", _template)
    with pytest.raises(AssertionError, match="expected your function"):
        check("02.1", 34)


def test_the_checkers_leave_the_global_rng_alone():
    torch.manual_seed(123)
    state = torch.get_rng_state()
    check("02.2", _solution("02.2"))
    check("03.3", _solution("03.3"))
    assert torch.equal(torch.get_rng_state(), state)


def test_registry_two_to_four_per_notebook_easiest_first():
    assert [e.id for e in list_exercises()] == IDS
    for nb, name in NOTEBOOKS.items():
        exs = list_exercises(nb)
        assert 2 <= len(exs) <= 4, nb
        assert list_exercises(name) == exs
        assert [e.id for e in exs] == [f"{nb}.{k}" for k in range(1, len(exs) + 1)]
        assert all(e.title and e.notebook == name for e in exs)
    assert get_exercise("07.2").title.startswith("Classifier-free guidance")


# ----------------------------------------------------------------------------------------------
# the notebooks and the solutions
# ----------------------------------------------------------------------------------------------


def _cells(nb: str):
    return json.loads((ROOT / "notebooks" / NOTEBOOKS[nb]).read_text())["cells"]


def _source(cell) -> str:
    return "".join(cell["source"])


def _is_exercise(cell) -> bool:
    return "exercise" in cell.get("metadata", {}).get("tags", [])


@pytest.mark.parametrize("nb", list(NOTEBOOKS))
def test_notebook_ends_with_its_exercises(nb):
    cells = _cells(nb)
    tagged = [k for k, c in enumerate(cells) if _is_exercise(c)]
    assert tagged and tagged == list(range(tagged[0], len(cells))), "exercise cells are the last ones"
    assert _source(cells[tagged[0]]).startswith("## Exercises")
    called = [i for c in cells for i in EXERCISES if c["cell_type"] == "code" and f'check("{i}",' in _source(c)]
    assert called == [e.id for e in list_exercises(nb)]               # each once, in order
    for c in cells[tagged[0]:]:
        if c["cell_type"] == "code" and "check(" in _source(c):
            assert _is_exercise(c)
    texts = " ".join(_source(c) for c in cells if c["cell_type"] == "markdown")
    for e in list_exercises(nb):
        assert f"**Exercise {e.id} ·" in texts, e.id


@pytest.mark.parametrize("nb", list(NOTEBOOKS))
def test_notebook_templates_run_and_are_not_attempted(nb):
    """The exercise cells alone (as the lead re-appends them) run, and every check says "not attempted"."""
    ns: dict = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for c in _cells(nb):
            if _is_exercise(c) and c["cell_type"] == "code":
                exec(compile(_source(c), f"{NOTEBOOKS[nb]}[exercise]", "exec"), ns)
    lines = [ln for ln in out.getvalue().splitlines() if ln.strip()]
    assert len(lines) == len(list_exercises(nb)) and all("not attempted yet" in ln for ln in lines), lines


def test_every_solution_module_has_exactly_the_registered_solutions():
    files = sorted(p.stem for p in SOLUTIONS.glob("ex*.py"))
    assert files == [f"ex{nb}" for nb in NOTEBOOKS]
    for nb in NOTEBOOKS:
        module = _solution_module(nb)
        names = sorted(n for n in vars(module) if n.startswith(f"ex{nb}_"))
        assert names == sorted(f"ex{nb}_{e.id.split('.')[1]}" for e in list_exercises(nb)), nb
    readme = (SOLUTIONS / "README.md").read_text()
    assert "check(" in readme


def test_the_stabilizer_exercise_measures_a_bias():
    """05.4's prediction: with an exact denoiser, thresholding pushes frame differences below the data's."""
    from diffgesture_lite.diffusion import VarianceSchedule

    predict, sch = _solution("05.4"), VarianceSchedule(500)
    naive, thr = predict(0, 0.2, sch), predict(25, 0.2, sch)
    assert math.isclose(naive, 2 * 0.2 ** 2, rel_tol=0.1)         # naive DDPM is close to the data
    assert thr < 0.8 * naive                                      # t0 = 25 takes a fifth of the motion away
