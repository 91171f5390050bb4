"""Advantage sampling: the distribution, the draws, and a training run that uses it."""

import dataclasses
import json
import math
import warnings

import pytest
import torch
from safetensors.torch import load_file

from arfm.cli import main
from arfm.train.checkpoint import resolve_checkpoint
from arfm.train.config import DataConfig
from arfm.train.loop import Trainer, TrainingError
from arfm.train.sampling import (
    AdvantageSampler,
    ShareShortfallWarning,
    advantage_probabilities,
    effective_share,
    temperature_for_share,
)
from tests.synthetic import make_metaworld_like
from tests.train.conftest import tiny_config


def _reference(adv, task, episode, temperature, unit):
    """The distribution by a plain loop over frames."""
    n = len(adv)
    a = list(map(float, adv))
    if unit == "episode":
        means = {}
        for e in set(episode.tolist()):
            vals = [a[i] for i in range(n) if int(episode[i]) == e]
            means[e] = sum(vals) / len(vals)
        a = [means[int(episode[i])] for i in range(n)]
    p = []
    for i in range(n):
        same = [j for j in range(n) if int(task[j]) == int(task[i])]
        z = sum(math.exp(a[j] / temperature) for j in same)
        p.append(math.exp(a[i] / temperature) / z * len(same) / n)
    return torch.tensor(p, dtype=torch.float64)


@pytest.mark.parametrize("unit", ["frame", "episode"])
@pytest.mark.parametrize("temperature", [0.3, 1.0, 5.0])
def test_probabilities_match_a_loop_and_keep_task_shares(unit, temperature):
    g = torch.Generator().manual_seed(0)
    episode = torch.repeat_interleave(torch.arange(7), torch.tensor([3, 5, 2, 6, 4, 4, 1]))
    task = torch.tensor([0, 1, 0, 2, 1, 2, 0])[episode]
    adv = torch.randn(len(episode), generator=g) * 2
    p = advantage_probabilities(adv, task, episode, temperature, unit)
    torch.testing.assert_close(p, _reference(adv, task, episode, temperature, unit))
    assert p.sum().item() == pytest.approx(1.0)
    for t in range(3):
        assert p[task == t].sum().item() == pytest.approx((task == t).double().mean().item())
    if unit == "episode":  # every frame of an episode is equally likely
        for e in range(7):
            assert torch.allclose(p[episode == e], p[episode == e][0])


def test_equal_advantages_give_the_uniform_distribution():
    task = torch.tensor([0, 0, 1, 1, 1])
    p = advantage_probabilities(torch.full((5,), 0.3), task, torch.arange(5), 1.0)
    torch.testing.assert_close(p, torch.full((5,), 0.2, dtype=torch.float64))


@pytest.mark.parametrize("target", [0.55, 0.7, 0.9])
def test_temperature_for_share_matches_the_closed_form(target):
    """One task, two episodes of n frames with mean advantages +d and -d: the better episode's
    mass q = sigmoid(2d / T) and the share 1 / (2 (q^2 + (1 - q)^2)), so the target share s
    needs q = (1 + sqrt(1/s - 1)) / 2 and T = 2d / logit(q)."""
    n, d = 4, 0.8
    episode = torch.repeat_interleave(torch.arange(2), n)
    noise = torch.tensor([0.3, -0.3, 0.1, -0.1] * 2, dtype=torch.float64)
    adv = d * (1 - 2 * episode).double() + noise
    task = torch.zeros(2 * n, dtype=torch.long)
    q = (1 + math.sqrt(1 / target - 1)) / 2
    expected = 2 * d / math.log(q / (1 - q))
    t = temperature_for_share(adv, task, episode, target, unit="episode")
    assert t == pytest.approx(expected, rel=1e-9)
    p = advantage_probabilities(adv, task, episode, t, "episode")
    assert effective_share(p) == pytest.approx(target, rel=1e-9)


def test_temperature_for_share_is_monotone_and_clamped():
    g = torch.Generator().manual_seed(1)
    episode = torch.repeat_interleave(torch.arange(9), torch.tensor([3, 5, 2, 6, 4, 4, 1, 7, 2]))
    task = torch.tensor([0, 1, 0, 2, 1, 2, 0, 1, 2])[episode]
    adv = torch.randn(len(episode), generator=g)
    temps = [temperature_for_share(adv, task, episode, s) for s in (0.2, 0.4, 0.6, 0.8)]
    assert temps == sorted(temps) and len(set(temps)) == 4
    # equal advantages: every temperature draws uniformly, the share is 1 at any T
    flat = torch.zeros(len(episode))
    assert temperature_for_share(flat, task, episode, 0.5) == 1e-3
    assert effective_share(advantage_probabilities(flat, task, episode, 1.0)) == pytest.approx(1)
    with pytest.raises(ValueError, match="target_share"):
        temperature_for_share(adv, task, episode, 0.0)


def test_draws_follow_the_distribution_and_ranks_slice_one_global_draw():
    adv = torch.tensor([2.0, 0.0, -2.0, 1.0])
    task = torch.zeros(4, dtype=torch.long)
    data = DataConfig(batch_size=4000, sampling="advantage")
    one = AdvantageSampler(adv, task, torch.arange(4), data, world=1, seed=3)
    freq = torch.bincount(one.rows(5, 0), minlength=4).double() / 4000
    assert torch.allclose(freq, one.p, atol=0.03)
    assert torch.equal(one.rows(5, 0), one.rows(5, 0))  # a function of (seed, step) only
    assert not torch.equal(one.rows(5, 0), one.rows(6, 0))
    half = dataclasses.replace(data, batch_size=2000)
    two = AdvantageSampler(adv, task, torch.arange(4), half, world=2, seed=3)
    assert torch.equal(torch.cat([two.rows(5, 0), two.rows(5, 1)]), one.rows(5, 0))
    assert 0 < one.effective_fraction < 1
    with pytest.raises(ValueError, match="NaN"):
        AdvantageSampler(torch.tensor([0.0, math.nan]), task[:2], torch.arange(2), data, 1, 0)


@pytest.mark.parametrize("share", [0.3, 0.6])
def test_auto_temperature_draws_from_the_target_share(share):
    g = torch.Generator().manual_seed(2)
    episode = torch.repeat_interleave(torch.arange(8), 5)
    task = (episode % 2).long()
    adv = torch.randn(len(episode), generator=g)
    data = DataConfig(
        batch_size=8, sampling="advantage", sampling_unit="episode",
        sampling_temperature="auto", sampling_target_share=share,
    )  # fmt: skip
    sampler = AdvantageSampler(adv, task, episode, data, world=1, seed=0)
    assert sampler.effective_fraction == pytest.approx(share, rel=1e-6)
    fixed = dataclasses.replace(data, sampling_temperature=sampler.temperature)
    same = AdvantageSampler(adv, task, episode, fixed, world=1, seed=0)
    assert torch.equal(same.rows(3, 0), sampler.rows(3, 0))  # auto is that fixed temperature
    with pytest.raises(ValueError, match="sampling_target_share"):
        DataConfig(sampling_target_share=0.0)


def test_a_target_share_below_the_datas_floor_warns_and_names_the_floor():
    """Two tasks of 3 episodes each: the narrowest draw is each task's best episode alone, a
    third of the frames, so a target of 0.1 cannot be met and says so; 0.5 can, silently."""
    episode = torch.repeat_interleave(torch.arange(6), 4)
    task = (episode % 2).long()
    adv = torch.tensor([0.0, 1.0, 2.0, 3.0, -1.0, 0.5]).repeat_interleave(4)
    data = DataConfig(
        batch_size=8, sampling="advantage", sampling_unit="episode",
        sampling_temperature="auto", sampling_target_share=0.1,
    )  # fmt: skip
    with pytest.warns(ShareShortfallWarning, match=r"as few as 0\.1 .* draws from 0\.333") as rec:
        narrow = AdvantageSampler(adv, task, episode, data, world=1, seed=0)
    assert "--data.sampling_target_share of at least 0.33" in str(rec[0].message)
    assert narrow.effective_fraction == pytest.approx(1 / 3, rel=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        wide = dataclasses.replace(data, sampling_target_share=0.5)
        assert AdvantageSampler(adv, task, episode, wide, 1, 0).effective_fraction == (
            pytest.approx(0.5, rel=1e-6)
        )
        # a fixed temperature asks for no share: nothing to fall short of
        AdvantageSampler(
            adv, task, episode, dataclasses.replace(data, sampling_temperature=1e-3), 1, 0
        )


def test_config_rejects_bad_sampling_settings():
    with pytest.raises(ValueError, match="sampling must be"):
        DataConfig(sampling="weighted")
    with pytest.raises(ValueError, match="temperature"):
        DataConfig(sampling="advantage", sampling_temperature=0.0)


def _sampling_config(dataset, out, steps, method="fm"):
    cfg = tiny_config(dataset, out, method=method, steps=steps, save_every=4)
    data = dataclasses.replace(cfg.data, sampling="advantage", sampling_temperature=0.5)
    return dataclasses.replace(cfg, data=data)


@pytest.mark.slow
def test_advantage_sampling_trains_and_resumes_bit_identically(labelled_dataset, tmp_path):
    Trainer(_sampling_config(labelled_dataset, tmp_path / "a", 8), progress=False).fit()
    Trainer(_sampling_config(labelled_dataset, tmp_path / "b", 4), progress=False).fit()
    Trainer(
        _sampling_config(labelled_dataset, tmp_path / "b", 8), resume=True, progress=False
    ).fit()
    a = load_file(str(resolve_checkpoint(tmp_path / "a") / "model.safetensors"))
    b = load_file(str(resolve_checkpoint(tmp_path / "b") / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    uniform = tiny_config(labelled_dataset, tmp_path / "u", method="fm", steps=8, save_every=4)
    Trainer(uniform, progress=False).fit()
    u = load_file(str(resolve_checkpoint(tmp_path / "u") / "model.safetensors"))
    assert not all(torch.equal(a[k], u[k]) for k in a)  # other frames were drawn


def test_advantage_sampling_needs_labels(tmp_path):
    root = make_metaworld_like(tmp_path / "ds", episodes=4, length=12)
    with pytest.raises(TrainingError, match=r"--data\.sampling advantage needs labels"):
        Trainer(_sampling_config(root, tmp_path / "run", 2), progress=False)


@pytest.mark.parametrize("method", ["fm_adv", "arfm_adv"])
def test_the_sampler_methods_train_with_their_sampler_and_record_it(
    labelled_dataset, tmp_path, method
):
    """--method fm_adv / arfm_adv draw episodes by advantage at the data's temperature (logged)
    and record those settings; arfm_adv also weights the batch (its ESS below 1)."""
    out = tmp_path / method
    argv = ["train", "--preset", "tiny", "--dataset", str(labelled_dataset), "--method", method,
            "--steps", "3", "--out", str(out), "--progress", "false"]  # fmt: skip
    assert main(argv) == 0
    saved = json.loads((out / "train_config.json").read_text())["data"]
    assert (saved["sampling"], saved["sampling_unit"], saved["sampling_temperature"]) == (
        "advantage", "episode", "auto",
    )  # fmt: skip
    rows = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert all(
        0 < r["train/sampled_frac"] < 1 and r["train/sampling_temperature"] > 0 for r in rows
    )
    weighted = any(r["train/ess_frac"] < 1 - 1e-6 for r in rows)
    assert weighted == (method == "arfm_adv")
