"""pi0_mini: pi0's structure at a size that trains on a laptop CPU.

    prefix  = [image patch tokens per camera | instruction byte tokens | state token(s)]
    suffix  = [noisy action chunk tokens fused with the flow time embedding]   (H tokens)

Every layer is a mixture of two transformers that share one attention: prefix tokens use the
"VLM" weights, suffix tokens the *action expert's* own weights (pi0's Gemma + action expert).
The attention is block-causal: prefix tokens attend only within the prefix (bidirectionally, to
its valid tokens); action tokens attend to the whole prefix and to each other. Hence the prefix
never depends on the noisy actions, and at inference its keys/values are computed once per
observation and cached while the Euler steps re-run only the action expert.

Observation modes: ``pixels`` (cameras + proprio state) and ``state`` (Meta-World's 39-dim
state + proprio). Both take the instruction. Batches use LeRobot's keys; see
:class:`arfm.policies.protocol.FlowPolicy` for the contract.

Shapes: B batch, H action horizon, D_a action dim, L_p prefix length, L_s = H suffix length,
W prefix width, E expert width, N heads, d head dim.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from arfm import config as cfg_io
from arfm.core.flow import (
    euler_integrate,
    interpolate,
    sample_time,
    target_velocity,
)
from arfm.core.reduce import per_sample_mse
from arfm.io import read_json_object
from arfm.policies import tokenizer
from arfm.policies.normalize import Normalizer
from arfm.policies.protocol import FlowLoss, camera_images
from arfm.policies.settings import Pi0MiniConfig


class RMSNorm(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.rms_norm(x, (x.shape[-1],), self.weight, eps=1e-6)


class StreamWeights(nn.Module):
    """One stream's half of a layer: its norms, QKV/output projections and MLP.

    ``finishes=False`` keeps only the QKV projection: the prefix stream of the last layer feeds
    the action tokens through its keys and values alone, so its output projection and MLP would
    be parameters without gradient (which DDP refuses).
    """

    def __init__(
        self, width: int, heads: int, head_dim: int, mlp_ratio: float, finishes: bool = True
    ):
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        self.norm_attn = RMSNorm(width)
        self.qkv = nn.Linear(width, 3 * heads * head_dim, bias=False)
        self.finishes = finishes
        if finishes:
            self.out = nn.Linear(heads * head_dim, width, bias=False)
            self.norm_mlp = RMSNorm(width)
            hidden = int(width * mlp_ratio)
            self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, width))

    def project(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """[B, L, W] -> q, k, v each [B, N, L, d]."""
        b, length, _ = x.shape
        qkv = self.qkv(self.norm_attn(x)).reshape(b, length, 3, self.heads, self.head_dim)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)
        return q, k, v

    def finish(self, x: torch.Tensor, attn: torch.Tensor) -> torch.Tensor:
        """Residual attention output and MLP; attn [B, N, L, d]. Identity when not finishing."""
        if not self.finishes:
            return x
        b, _, length, _ = attn.shape
        x = x + self.out(attn.transpose(1, 2).reshape(b, length, -1))
        return x + self.mlp(self.norm_mlp(x))


class SharedAttentionLayer(nn.Module):
    def __init__(self, config: Pi0MiniConfig, last: bool = False):
        super().__init__()
        args = (config.heads, config.head_dim, config.mlp_ratio)
        self.prefix = StreamWeights(config.width, *args, finishes=not last)
        self.expert = StreamWeights(config.expert_width, *args)

    def forward_prefix(self, xp: torch.Tensor, prefix_attn: torch.Tensor):
        """Prefix only (it cannot see the suffix): returns new xp and its (k, v) for the cache."""
        q, k, v = self.prefix.project(xp)
        if not self.prefix.finishes:
            return xp, (k, v)
        attn = F.scaled_dot_product_attention(q, k, v, attn_mask=prefix_attn)
        return self.prefix.finish(xp, attn), (k, v)

    def forward_suffix(self, xs: torch.Tensor, kv: tuple, suffix_attn: torch.Tensor):
        """Action tokens attending to the cached prefix keys/values and to each other."""
        q, k, v = self.expert.project(xs)
        k = torch.cat([kv[0], k], dim=2)
        v = torch.cat([kv[1], v], dim=2)
        attn = F.scaled_dot_product_attention(q, k, v, attn_mask=suffix_attn)
        return self.expert.finish(xs, attn)

    def forward_joint(self, xp, xs, joint_attn):
        """Both streams in one attention over the concatenated sequence (training path)."""
        qp, kp, vp = self.prefix.project(xp)
        qs, ks, vs = self.expert.project(xs)
        q = torch.cat([qp, qs], dim=2)
        k = torch.cat([kp, ks], dim=2)
        v = torch.cat([vp, vs], dim=2)
        attn = F.scaled_dot_product_attention(q, k, v, attn_mask=joint_attn)
        lp = xp.shape[1]
        return self.prefix.finish(xp, attn[:, :, :lp]), self.expert.finish(xs, attn[:, :, lp:])


def sinusoidal_time_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """pi0's sine-cosine embedding of the flow time, periods from 4e-3 to 4. [B] -> [B, dim]."""
    half = dim // 2
    fraction = torch.linspace(0.0, 1.0, half, device=t.device, dtype=torch.float32)
    period = 4e-3 * (4.0 / 4e-3) ** fraction
    angle = t.float()[:, None] * (2 * math.pi / period)[None, :]
    emb = torch.cat([torch.sin(angle), torch.cos(angle)], dim=1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class Pi0Mini(nn.Module):
    """The compact pi0-style VLA flow policy. Implements :class:`FlowPolicy`."""

    name = "pi0_mini"

    def __init__(self, config: Pi0MiniConfig):
        super().__init__()
        self.config = config
        c = config
        self.normalizer = Normalizer(c.normalized_keys)
        if c.obs_mode == "pixels":
            grid = c.image_size // c.patch_size
            self.patch_embed = nn.Conv2d(3, c.width, kernel_size=c.patch_size, stride=c.patch_size)
            self.patch_pos = nn.Parameter(torch.zeros(len(c.cameras), grid * grid, c.width))
        else:
            self.env_state_embed = nn.Linear(c.env_state_dim, c.width)
        self.text_embed = nn.Embedding(tokenizer.VOCAB_SIZE, c.width, padding_idx=tokenizer.PAD_ID)
        self.text_pos = nn.Parameter(torch.zeros(c.max_text_tokens, c.width))
        self.state_embed = nn.Linear(c.state_dim, c.width)
        self.type_embed = nn.Parameter(torch.zeros(3, c.width))  # image, text, state tokens

        e = c.expert_width
        self.action_in = nn.Linear(c.action_dim, e)
        self.action_time_mlp = nn.Sequential(nn.Linear(2 * e, e), nn.SiLU(), nn.Linear(e, e))
        self.action_pos = nn.Parameter(torch.zeros(c.horizon, e))
        self.layers = nn.ModuleList(
            SharedAttentionLayer(c, last=i == c.depth - 1) for i in range(c.depth)
        )
        self.final_norm = RMSNorm(e)
        self.action_out = nn.Linear(e, c.action_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        for p in (self.text_pos, self.action_pos, self.type_embed):
            nn.init.normal_(p, std=0.02)
        if self.config.obs_mode == "pixels":
            nn.init.normal_(self.patch_pos, std=0.02)

    # ----------------------------------------------------------------------------- prefix
    def embed_prefix(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Prefix tokens [B, L_p, W] and their validity [B, L_p] from an observation batch."""
        c = self.config
        device = self.text_pos.device
        state = torch.as_tensor(obs[c.state_key], device=device).float()
        b = state.shape[0]
        tokens, valid = [], []
        if c.obs_mode == "pixels":
            for i, key in enumerate(c.cameras):
                if key not in obs:
                    raise KeyError(f"observation lacks camera {key!r} (pixels mode)")
                img = camera_images(obs[key]).to(device)
                if img.shape[-1] != c.image_size or img.shape[-2] != c.image_size:
                    raise ValueError(
                        f"{key} has size {tuple(img.shape[-2:])}, the policy expects {c.image_size}"
                    )
                patches = self.patch_embed(img * 2 - 1).flatten(2).transpose(1, 2)
                tokens.append(patches + self.patch_pos[i] + self.type_embed[0])
                valid.append(torch.ones(b, patches.shape[1], dtype=torch.bool, device=device))
        else:
            env = self.normalizer.normalize(
                c.env_state_key, torch.as_tensor(obs[c.env_state_key], device=device).float()
            )
            tokens.append((self.env_state_embed(env) + self.type_embed[2])[:, None])
            valid.append(torch.ones(b, 1, dtype=torch.bool, device=device))
        text_ids, text_valid = self.tokenize(obs, b)
        tokens.append(self.text_embed(text_ids.to(device)) + self.text_pos + self.type_embed[1])
        valid.append(text_valid.to(device))
        state_tok = self.state_embed(self.normalizer.normalize(c.state_key, state))
        tokens.append((state_tok + self.type_embed[2])[:, None])
        valid.append(torch.ones(b, 1, dtype=torch.bool, device=device))
        return torch.cat(tokens, dim=1), torch.cat(valid, dim=1)

    def tokenize(self, obs: dict, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        if "observation.language.tokens" in obs:
            return obs["observation.language.tokens"], obs[
                "observation.language.attention_mask"
            ].bool()
        task = obs.get("task")
        if task is None:
            raise KeyError("observation lacks 'task' (the instruction strings)")
        texts = [task] * batch if isinstance(task, str) else list(task)
        if len(texts) != batch:
            raise ValueError(f"{len(texts)} instructions for a batch of {batch}")
        return tokenizer.encode(texts, self.config.max_text_tokens)

    def run_prefix(self, prefix: torch.Tensor, valid: torch.Tensor) -> list[tuple]:
        """All layers on the prefix alone; returns each layer's (k, v) [B, N, L_p, d]."""
        attn = valid[:, None, None, :]  # prefix tokens see the valid prefix tokens
        cache = []
        x = prefix
        for layer in self.layers:
            x, kv = layer.forward_prefix(x, attn)
            cache.append(kv)
        return cache

    # ----------------------------------------------------------------------------- suffix
    def embed_suffix(self, x_t: torch.Tensor, time: torch.Tensor) -> torch.Tensor:
        """Noisy chunk [B, H, D_a] and time [B] -> action tokens [B, H, E]."""
        a = self.action_in(x_t)
        t = sinusoidal_time_embedding(time, a.shape[-1]).to(a.dtype)[:, None].expand_as(a)
        return self.action_time_mlp(torch.cat([a, t], dim=-1)) + self.action_pos

    def run_suffix(self, cache, valid, xs: torch.Tensor) -> torch.Tensor:
        """Expert-stream tokens [B, L_s, E] through every layer, attending to the cached prefix
        keys/values and to each other (not to any other suffix tokens); their final states."""
        ones = torch.ones(valid.shape[0], xs.shape[1], dtype=torch.bool, device=valid.device)
        attn = torch.cat([valid, ones], dim=1)[:, None, None, :]
        for layer, kv in zip(self.layers, cache, strict=True):
            xs = layer.forward_suffix(xs, kv, attn)
        return xs

    def velocity_from_cache(self, cache, valid, x_t, time) -> torch.Tensor:
        """v(x_t, t) [B, H, D_a] given the cached prefix keys/values."""
        xs = self.run_suffix(cache, valid, self.embed_suffix(x_t, time))
        return self.action_out(self.final_norm(xs))

    def joint_forward(self, prefix, valid, x_t, time) -> tuple[torch.Tensor, torch.Tensor]:
        """Training path: both streams together under the block-causal mask.

        Returns the final prefix states [B, L_p, W] and the velocity [B, H, D_a].
        """
        xs = self.embed_suffix(x_t, time)
        lp, h = prefix.shape[1], xs.shape[1]
        block = torch.cat([torch.zeros(lp, dtype=torch.long), torch.ones(h, dtype=torch.long)])
        block = block.to(valid.device)
        causal = block[None, :] <= block[:, None]  # [L, L]: query row i may see key j
        keys_valid = torch.cat(
            [valid, torch.ones(valid.shape[0], h, dtype=torch.bool, device=valid.device)], dim=1
        )
        attn = causal[None, None] & keys_valid[:, None, None, :]
        xp = prefix
        for layer in self.layers:
            xp, xs = layer.forward_joint(xp, xs, attn)
        return xp, self.action_out(self.final_norm(xs))

    # ----------------------------------------------------------------------------- protocol
    def forward(self, batch: dict, noise=None, time=None) -> FlowLoss:
        """The per-sample loss, through ``forward`` so that DDP's gradient hooks see it."""
        return FlowLoss(self.per_sample_loss(batch, noise=noise, time=time), {})

    def per_sample_loss(self, batch: dict, noise=None, time=None) -> torch.Tensor:
        """Flow-matching loss per sample [B] (docs/algorithm.md), padded chunk steps masked."""
        actions, noise, time = self.flow_inputs(batch, noise, time)
        prefix, valid = self.embed_prefix(batch)
        _, v = self.joint_forward(prefix, valid, interpolate(actions, noise, time), time)
        return self.flow_loss(batch, v, actions, noise)

    def flow_inputs(self, batch: dict, noise=None, time=None):
        """The normalised action chunk [B, H, D_a] with its noise [B, H, D_a] and times [B]
        (drawn here when None)."""
        c = self.config
        actions = self.normalizer.normalize(
            "action", torch.as_tensor(batch["action"], device=self.text_pos.device).float()
        )
        if actions.dim() != 3 or actions.shape[1:] != (c.horizon, c.action_dim):
            raise ValueError(
                f"action must be [B, {c.horizon}, {c.action_dim}], got {tuple(actions.shape)}"
            )
        if noise is None:
            noise = torch.randn_like(actions)
        if time is None:
            time = sample_time(
                actions.shape[0], distribution=c.time_distribution, device=actions.device
            )
        return actions, noise, time

    def flow_loss(self, batch: dict, v, actions, noise) -> torch.Tensor:
        """Per-sample MSE [B] of the velocity v [B, H, D_a] against eps - A, padding masked."""
        is_pad = batch.get("action_is_pad")
        if is_pad is not None:
            is_pad = torch.as_tensor(is_pad, device=actions.device)
        return per_sample_mse(v.float(), target_velocity(actions, noise), is_pad)

    @torch.no_grad()
    def sample_actions(self, obs: dict, num_steps: int | None = None, noise=None) -> torch.Tensor:
        """Action chunks [B, H, D_a] in the dataset's units, by Euler from noise (KV-cached)."""
        c = self.config
        prefix, valid = self.embed_prefix(obs)
        cache = self.run_prefix(prefix, valid)
        b = prefix.shape[0]
        if noise is None:
            noise = torch.randn(b, c.horizon, c.action_dim, device=prefix.device)
        x0 = euler_integrate(
            self.velocity_field(cache, valid),
            noise.to(prefix.dtype),
            num_steps or c.num_inference_steps,
        )
        return self.normalizer.unnormalize("action", x0.float())

    def velocity_field(self, cache, valid):
        """v(x, t) of one observation batch for the Euler steps, given its prefix cache."""
        return lambda x, t: self.velocity_from_cache(cache, valid, x, t)

    # ----------------------------------------------------------------------------- files
    def save_pretrained(self, directory: str | Path) -> None:
        """``config.json`` + ``model.safetensors`` (normalisation statistics included)."""
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        (directory / "config.json").write_text(json.dumps(self.pretrained_config(), indent=2))
        state = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        save_file(state, str(directory / "model.safetensors"))

    def pretrained_config(self) -> dict:
        """What ``config.json`` holds: the policy's type under ``policy`` (what loaders dispatch
        on) and the configuration its constructor takes."""
        return {"policy": self.name, "config": cfg_io.to_dict(self.config)}

    @classmethod
    def from_config(cls, payload: dict) -> Pi0Mini:
        """A freshly initialised policy from the contents of a ``config.json``."""
        return cls(cfg_io.from_dict(Pi0MiniConfig, payload["config"]))

    @classmethod
    def from_pretrained(cls, directory: str | Path, device: str | torch.device = "cpu") -> Pi0Mini:
        directory = Path(directory)
        payload = read_json_object(directory / "config.json")
        if payload.get("policy") != cls.name:
            raise ValueError(
                f"{directory} holds a {payload.get('policy')!r} policy, not {cls.name}"
            )
        policy = cls.from_config(payload)
        policy.load_weights(directory)
        return policy.to(device)

    def load_weights(self, directory: str | Path) -> None:
        """Load the weights ``save_pretrained`` wrote into ``directory`` (in place, strictly)."""
        from arfm.policies.weights import WEIGHTS_FILE, load_into

        load_into(self, Path(directory) / WEIGHTS_FILE)
