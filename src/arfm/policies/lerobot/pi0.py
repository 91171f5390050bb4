"""LeRobot's ``PI0Policy`` and ``PI05Policy`` (lerobot 0.6.1): the model calls and an offline tiny.

The adapter (:mod:`arfm.policies.lerobot.adapter`) needs two things LeRobot's public ``forward``
does not give: the element-wise loss for a *given* noise and flow time (LeRobot draws both
inside), and sampling from a given noise. Both go through the private pieces that ``forward`` and
``predict_action_chunk`` themselves use (``_preprocess_images``, ``prepare_state``,
``prepare_action``, ``model.forward``, ``model.sample_actions``), which is why lerobot is pinned
to an exact version.

pi0 and pi05 differ in one place here: pi05 has no state input to the model (its preprocessor
writes the discretised state into the prompt), so ``model.forward`` / ``sample_actions`` take
no ``state``.

The *tiny* builders make randomly initialised pi0/pi05 models of a few hundred thousand trainable
parameters (plus PaliGemma's 257k-token embedding) without the hub: LeRobot sizes its Gemma
backbones by name (``gemma_300m``, ``gemma_2b``) and hard-codes a 400M-parameter SigLIP, so
:func:`tiny_backbone` swaps both for small ones while a policy is built or loaded. A tiny policy's
``config.json`` still names the stock variants; :mod:`arfm.policies.lerobot` records the tiny sizes
beside it (``arfm_lerobot.json``) and re-enters :func:`tiny_backbone` when loading.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator
from dataclasses import dataclass

import torch

#: Kind -> (modeling module, policy class, config class, processor factory).
_MODULES = {
    "pi0": ("lerobot.policies.pi0", "PI0Policy", "PI0Config", "make_pi0_pre_post_processors"),
    "pi05": ("lerobot.policies.pi05", "PI05Policy", "PI05Config", "make_pi05_pre_post_processors"),
}


@dataclass(frozen=True)
class TinySizes:
    """Sizes of a tiny PaliGemma + action expert (the Gemma code needs 8 heads, 1 KV head)."""

    vlm_width: int = 32
    """Width of the language model."""
    expert_width: int = 16
    """Width of the action expert."""
    depth: int = 2
    """Layers of both (pi0 runs them layer by layer together)."""
    mlp_dim: int = 64
    """MLP width of both."""
    head_dim: int = 8
    """Attention head size (8 query heads, 1 key/value head)."""
    vision_width: int = 32
    """Width of the SigLIP vision tower."""
    vision_layers: int = 1
    """Layers of the vision tower."""
    patch_size: int = 8
    """Vision patch size in pixels."""


def modules(kind: str):
    """(modeling module, policy class, config class, processor factory) of ``kind``."""
    if kind not in _MODULES:
        raise ValueError(f"not a pi0-family kind: {kind!r} (one of {', '.join(_MODULES)})")
    package, policy, config, processors = _MODULES[kind]
    modeling = importlib.import_module(f"{package}.modeling_{kind}")
    configuration = importlib.import_module(f"{package}.configuration_{kind}")
    processor = importlib.import_module(f"{package}.processor_{kind}")
    return (
        modeling,
        getattr(modeling, policy),
        getattr(configuration, config),
        getattr(processor, processors),
    )


@contextlib.contextmanager
def tiny_backbone(kind: str, sizes: TinySizes) -> Iterator[None]:
    """While active, ``kind``'s policies are built with the tiny backbone ``sizes``."""
    modeling = modules(kind)[0]
    base = modeling.PaliGemmaWithExpertModel
    gemma = modeling.GemmaConfig
    vlm = gemma(sizes.vlm_width, sizes.depth, sizes.mlp_dim, 8, 1, sizes.head_dim)
    expert = gemma(sizes.expert_width, sizes.depth, sizes.mlp_dim, 8, 1, sizes.head_dim)
    stock = modeling.CONFIG_MAPPING

    class _SmallVision(dict):
        """CONFIG_MAPPING whose PaliGemma config starts from a small SigLIP."""

        def __getitem__(self, name):
            if name != "paligemma":
                return stock[name]
            return lambda: stock["paligemma"](
                vision_config={
                    "model_type": "siglip_vision_model",
                    "hidden_size": sizes.vision_width,
                    "num_hidden_layers": sizes.vision_layers,
                    "num_attention_heads": 2,
                    "patch_size": sizes.patch_size,
                }
            )

    class TinyPaliGemmaWithExpert(base):
        def __init__(self, vlm_config, action_expert_config, *args, precision="float32", **kw):
            super().__init__(vlm_config, action_expert_config, *args, precision=precision, **kw)
            # LeRobot fixes the vision projection at 2048 (the 2B model's width); project to ours.
            model = self.paligemma.model
            model.multi_modal_projector.linear = torch.nn.Linear(
                sizes.vision_width, sizes.vlm_width
            )
            model.config.vision_config.projection_dim = sizes.vlm_width
            self.to_bfloat16_for_selected_params(precision)
            self._set_requires_grad()

    def get_gemma_config(variant: str):
        if variant == "gemma_2b":
            return vlm
        if variant == "gemma_300m":
            return expert
        raise ValueError(f"Unknown variant: {variant}")

    saved = (modeling.PaliGemmaWithExpertModel, modeling.get_gemma_config, modeling.CONFIG_MAPPING)
    modeling.PaliGemmaWithExpertModel = TinyPaliGemmaWithExpert
    modeling.get_gemma_config = get_gemma_config
    modeling.CONFIG_MAPPING = _SmallVision()
    try:
        yield
    finally:
        modeling.PaliGemmaWithExpertModel, modeling.get_gemma_config, modeling.CONFIG_MAPPING = (
            saved
        )


def local_tokenizer():
    """A byte-level tokenizer built in code (no files, no hub): every string tokenises.

    Ids are 0..257 (pad, unk, then the 256 byte symbols), far inside PaliGemma's vocabulary, so
    it can stand in for the gated PaliGemma tokenizer in tests and offline tiny runs.
    """
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    alphabet = pre_tokenizers.ByteLevel.alphabet()
    vocab = {"<pad>": 0, "<unk>": 1} | {ch: i + 2 for i, ch in enumerate(sorted(alphabet))}
    tok = Tokenizer(models.BPE(vocab=vocab, merges=[], unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", unk_token="<unk>")


def _language(batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

    return batch[OBS_LANGUAGE_TOKENS], batch[OBS_LANGUAGE_ATTENTION_MASK]


def model_losses(policy, batch: dict, noise: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
    """Element-wise flow-matching loss [B, H, max_action_dim] of a preprocessed ``batch`` for
    the given ``noise`` [B, H, max_action_dim] and ``time`` [B] (LeRobot's time convention is
    arfm's: x_t = t noise + (1 - t) actions)."""
    images, img_masks = policy._preprocess_images(batch)
    tokens, masks = _language(batch)
    actions = policy.prepare_action(batch)
    if policy.name == "pi05":
        return policy.model.forward(images, img_masks, tokens, masks, actions, noise, time)
    state = policy.prepare_state(batch)
    return policy.model.forward(images, img_masks, tokens, masks, state, actions, noise, time)


def sample_chunk(policy, batch: dict, noise: torch.Tensor, num_steps: int) -> torch.Tensor:
    """Normalised action chunks [B, H, max_action_dim] (not truncated to the real action dim)
    by ``num_steps`` Euler steps from ``noise``, for a preprocessed ``batch``."""
    images, img_masks = policy._preprocess_images(batch)
    tokens, masks = _language(batch)
    if policy.name == "pi05":
        return policy.model.sample_actions(
            images, img_masks, tokens, masks, noise=noise, num_steps=num_steps
        )
    state = policy.prepare_state(batch)
    return policy.model.sample_actions(
        images, img_masks, tokens, masks, state, noise=noise, num_steps=num_steps
    )
