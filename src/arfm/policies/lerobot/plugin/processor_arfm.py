"""Processors of the lerobot-train plugin: exactly LeRobot's for the wrapped policy (a tiny
pi0/pi05 gets arfm's offline byte-level tokenizer instead of the gated PaliGemma one)."""

from __future__ import annotations

import contextlib

from lerobot.policies.pi0.processor_pi0 import make_pi0_pre_post_processors
from lerobot.policies.pi05.processor_pi05 import make_pi05_pre_post_processors
from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

from arfm.policies.lerobot.factory import tokenizer_override


def _tiny_tokenizer(config):
    if not config.arfm.tiny:
        return contextlib.nullcontext()
    from arfm.policies.lerobot.pi0 import local_tokenizer

    return tokenizer_override(local_tokenizer())


def make_arfm_pi0_pre_post_processors(config, dataset_stats=None):
    with _tiny_tokenizer(config):
        return make_pi0_pre_post_processors(config, dataset_stats)


def make_arfm_pi05_pre_post_processors(config, dataset_stats=None):
    with _tiny_tokenizer(config):
        return make_pi05_pre_post_processors(config, dataset_stats)


def make_arfm_smolvla_pre_post_processors(config, dataset_stats=None):
    return make_smolvla_pre_post_processors(config, dataset_stats)
