"""LeRobot's pi0, pi05 and smolvla through arfm's adapter, on tiny offline models (no hub)."""

from __future__ import annotations

import json

import pytest
import torch

from arfm.policies.lerobot import LeRobotConfig, build, load
from arfm.policies.lerobot.adapter import SIDE_FILE
from arfm.policies.lerobot.pi0 import TinySizes, local_tokenizer, modules, tiny_backbone

pytestmark = pytest.mark.lerobot

KINDS = ("pi0", "pi05", "smolvla")


@pytest.fixture(scope="module", params=KINDS)
def tiny(request, camera_dataset, tmp_path_factory):
    torch.manual_seed(0)
    work = tmp_path_factory.mktemp(request.param)
    return build(LeRobotConfig(kind=request.param, tiny=True), camera_dataset, work_dir=work)


def raw_batch(policy, dataset, rows=(0, 3, 9, 11)):
    from arfm.data.chunks import FrameStore, Selection

    c = policy.config
    store = FrameStore(
        str(dataset), [*c.cameras, c.state_key], c.horizon, Selection((), None), progress=False
    )
    batch = store.batch(torch.tensor(rows))
    for cam in c.cameras:
        batch[cam] = batch[cam].float() / 255.0
    return batch


def draws(policy, b, seed=1):
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(b, *policy.config.noise_shape, generator=g)
    time = torch.rand(b, generator=g) * 0.98 + 0.01
    return noise, time


def test_tiny_model_is_small_and_built_offline(tiny):
    import os

    assert os.environ["HF_HUB_OFFLINE"] == "1"
    c = tiny.policy.config
    assert tiny.config.noise_shape == (c.chunk_size, c.max_action_dim)
    assert tiny.config.action_dim == 4 and tiny.config.image_size == 32
    if tiny.kind != "smolvla":
        vision = tiny.policy.model.paligemma_with_expert.paligemma.model.vision_tower
        assert sum(p.numel() for p in vision.parameters()) < 1_000_000  # not the 400M SigLIP


def test_loss_equals_lerobot_forward_without_padding(tiny, camera_dataset):
    """With no padded step, arfm's per-sample loss is LeRobot's reduction="none"."""
    batch = raw_batch(tiny, camera_dataset, rows=(0, 1, 2, 3))
    assert not batch["action_is_pad"].any()
    noise, time = draws(tiny, 4)
    mine = tiny(batch, noise=noise, time=time).per_sample
    proc = tiny._lerobot_batch(batch, with_action=True)
    model = tiny.policy.model
    model.sample_noise = lambda shape, device: noise.to(device)
    model.sample_time = lambda b, device: time.to(device)
    try:
        theirs, _ = tiny.policy.forward(proc, reduction="none")
    finally:
        del model.sample_noise, model.sample_time
    assert mine.shape == (4,)
    torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-6)


def test_padded_steps_are_masked(tiny, camera_dataset):
    """Rows near the episode end: the loss is the mean over valid steps and the 4 real dims
    (a slow reference loop over the element-wise loss), which LeRobot's plain mean is not."""
    batch = raw_batch(tiny, camera_dataset, rows=(9, 11, 4, 10))
    pad = batch["action_is_pad"]
    assert pad.any() and not pad.all(dim=1).any()
    noise, time = draws(tiny, 4, seed=2)
    mine = tiny(batch, noise=noise, time=time).per_sample
    proc = tiny._lerobot_batch(batch, with_action=True)
    elem = tiny.ops.model_losses(tiny.policy, proc, noise, time)
    for i in range(4):
        vals = [elem[i, h, d] for h in range(elem.shape[1]) if not pad[i, h] for d in range(4)]
        torch.testing.assert_close(mine[i], torch.stack(vals).mean(), rtol=1e-5, atol=1e-6)
    assert not torch.allclose(mine, elem[:, :, :4].mean(dim=(1, 2)))


def test_gradients_reach_the_model(tiny, camera_dataset):
    batch = raw_batch(tiny, camera_dataset)
    noise, time = draws(tiny, 4)
    tiny.zero_grad()
    tiny(batch, noise=noise, time=time).per_sample.mean().backward()
    grads = [p.grad for p in tiny.policy.model.action_out_proj.parameters()]
    assert all(g is not None and g.abs().sum() > 0 for g in grads)


def test_sampling_is_deterministic_and_unnormalised(tiny, camera_dataset):
    batch = raw_batch(tiny, camera_dataset)
    obs = {k: v for k, v in batch.items() if k not in ("action", "action_is_pad")}
    noise, _ = draws(tiny, 4)
    a = tiny.sample_actions(obs, num_steps=3, noise=noise)
    b = tiny.sample_actions(obs, num_steps=3, noise=noise)
    assert a.shape == (4, tiny.config.horizon, 4)
    torch.testing.assert_close(a, b)
    # The postprocessor undoes the normaliser: the model's own chunk, unnormalised by hand.
    proc = tiny._lerobot_batch(obs, with_action=False)
    raw = tiny.ops.sample_chunk(tiny.policy, proc, noise, 3)[:, :, :4]
    stats = tiny.postprocessor.steps[0]._tensor_stats["action"]
    if tiny.kind != "pi05":  # MEAN_STD
        expected = raw * stats["std"] + stats["mean"]
    else:  # QUANTILES: [-1, 1] <-> [q01, q99]
        expected = (raw + 1) / 2 * (stats["q99"] - stats["q01"]) + stats["q01"]
    torch.testing.assert_close(a, expected, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("kind", ("pi0", "pi05"))
def test_saved_policy_reloads_with_lerobot_from_pretrained(kind, camera_dataset, tmp_path):
    from lerobot.policies.factory import make_pre_post_processors

    tiny = build(LeRobotConfig(kind=kind, tiny=True), camera_dataset)
    tiny.save_pretrained(tmp_path)
    record = json.loads((tmp_path / SIDE_FILE).read_text())
    assert record["kind"] == tiny.kind and record["tiny"] is not None
    _, policy_cls, _, _ = modules(tiny.kind)
    # LeRobot's own loader; only the backbone sizes (recorded beside) need the tiny context.
    with tiny_backbone(tiny.kind, TinySizes(**record["tiny"])):
        theirs = policy_cls.from_pretrained(tmp_path)
    mine = tiny.policy.state_dict()
    for key, value in theirs.state_dict().items():
        torch.testing.assert_close(value, mine[key])
    pre, _ = make_pre_post_processors(
        theirs.config,
        pretrained_path=str(tmp_path),
        preprocessor_overrides={"tokenizer_processor": {"tokenizer": local_tokenizer()}},
    )
    batch = raw_batch(tiny, camera_dataset)
    ours = tiny._lerobot_batch(batch, with_action=True)
    again = pre(
        {k: batch[k] for k in (*tiny.config.cameras, "observation.state", "task", "action")}
    )
    torch.testing.assert_close(again["action"], ours["action"])


def test_saved_policy_moves_and_reloads(tiny, camera_dataset, tmp_path):
    """A checkpoint folder is self-contained: moved elsewhere, arfm's loader gives back the
    same losses and actions (a tiny smolvla carries its VLM folder along)."""
    import shutil

    tiny.save_pretrained(tmp_path / "a")
    shutil.move(tmp_path / "a", tmp_path / "b")
    again = load(tmp_path / "b")
    batch = raw_batch(tiny, camera_dataset)
    noise, time = draws(tiny, 4)
    torch.testing.assert_close(
        again(batch, noise=noise, time=time), tiny(batch, noise=noise, time=time)
    )
    obs = {k: v for k, v in batch.items() if k not in ("action", "action_is_pad")}
    torch.testing.assert_close(
        again.sample_actions(obs, num_steps=2, noise=noise),
        tiny.sample_actions(obs, num_steps=2, noise=noise),
    )


def test_fine_tuning_takes_the_new_datasets_statistics(tiny, camera_dataset, tmp_path):
    """Built from a pretrained folder, the policy keeps its weights and normalises with the
    statistics of the dataset it is fine-tuned on (as lerobot-train does)."""
    from tests.synthetic import make_metaworld_like

    other = make_metaworld_like(tmp_path / "other", episodes=2, length=12, image_size=32, seed=7)
    tiny.save_pretrained(tmp_path / "ckpt")
    tuned = build(LeRobotConfig(kind=tiny.kind, path=str(tmp_path / "ckpt")), other)
    for key, value in tiny.policy.state_dict().items():
        torch.testing.assert_close(tuned.policy.state_dict()[key], value)
    stats = json.loads((other / "meta" / "stats.json").read_text())["observation.state"]
    state = torch.randn(3, 4)
    pre = tuned._lerobot_batch(
        {"observation.state": state, "task": ["open the drawer"] * 3,
         **{cam: torch.rand(3, 3, 32, 32) for cam in tuned.config.cameras}},
        with_action=False,
    )  # fmt: skip
    if tiny.kind == "pi05":  # QUANTILES: [q01, q99] -> [-1, 1]
        lo, hi = torch.tensor(stats["q01"]), torch.tensor(stats["q99"])
        expected = 2 * (state - lo) / (hi - lo + 1e-8) - 1
    else:  # MEAN_STD
        mean, std = torch.tensor(stats["mean"]), torch.tensor(stats["std"])
        expected = (state - mean) / (std + 1e-8)
    torch.testing.assert_close(pre["observation.state"], expected)


def test_bad_inputs_have_clear_errors(tiny, camera_dataset, tmp_path):
    batch = raw_batch(tiny, camera_dataset)
    with pytest.raises(ValueError, match="noise must be"):
        tiny(batch, noise=torch.zeros(4, tiny.config.horizon, 4))
    with pytest.raises(FileNotFoundError, match="not a LeRobot pretrained folder"):
        build(LeRobotConfig(kind=tiny.kind, path=str(tmp_path)), camera_dataset)
    with pytest.raises(ValueError, match="lerobot:pi0"):
        LeRobotConfig(path=str(tmp_path))
    with pytest.raises(ValueError, match="data_key=policy_key"):
        LeRobotConfig(kind="pi0", rename_map="a=b,c")


def test_a_checkpoint_with_another_time_distribution_is_refused(camera_dataset, tmp_path):
    policy = build(LeRobotConfig(kind="pi0", tiny=True), camera_dataset)
    policy.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    config["time_sampling_beta_alpha"] = 2.0
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="flow times"):
        build(LeRobotConfig(kind="pi0", path=str(tmp_path)), camera_dataset)


def test_a_plain_lerobot_folder_loads_without_arfms_side_file(camera_dataset, tmp_path):
    """What LeRobot alone saves (here a tiny smolvla, whose VLM folder travels with it) loads."""
    import os

    policy = build(LeRobotConfig(kind="smolvla", tiny=True), camera_dataset, work_dir=tmp_path)
    policy.save_pretrained(tmp_path / "ckpt")
    os.remove(tmp_path / "ckpt" / SIDE_FILE)
    again = load(tmp_path / "ckpt")
    batch = raw_batch(policy, camera_dataset)
    noise, time = draws(policy, 4)
    torch.testing.assert_close(
        again(batch, noise=noise, time=time), policy(batch, noise=noise, time=time)
    )
    with pytest.raises(FileNotFoundError, match=r"no config\.json"):
        load(tmp_path)
