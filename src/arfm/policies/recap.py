"""A RECAP-style baseline on pi0_mini: advantage-conditioned flow matching with classifier-free
guidance (pi*0.6, "RL with Experience and Corrections via Advantage-conditioned Policies",
Physical Intelligence, arXiv 2511.14759), on arfm's labels instead of a learned value function.

RECAP trains the policy on every frame, told whether the frame's action was an improvement:

    I_t = 1[R*_t > eps_task]                                     the improvement indicator
    loss = uniform flow matching on p(A | o, I)                  I dropped at random (rate p)
    inference: I = 1, and optionally v = v_u + w (v_c - v_u)      classifier-free guidance

``R*_t`` is the frame's advantage from ``arfm label`` (the column ``advantage``), so the
indicator needs no learned value function: the labels already rank the frames. The threshold is
per task: ``eps_task`` is the (1 - ``positive_share``)-quantile of R* over that task's frames in
the training selection, so ``positive_share`` (0.3 by default, the share pi*0.6 reports for its
positive data) of every task's frames count as improvements whatever the task's advantage scale.
The thresholds are computed from the data at the start of training (:meth:`fit_labels`); they
are not needed at inference, where I = 1.

The indicator enters as one extra prefix token (as pi*0.6 writes it into the prompt): a learned
embedding of three codes, 0 (not an improvement), 1 (an improvement) and 2 (dropped: the
unconditional model), seen by the action tokens through attention like the instruction. In
training each sample's code is replaced by 2 with probability ``dropout``, so one network is
both the conditional and the unconditional model. At inference the velocity is the conditional
one (``guidance`` w = 1, the default), or with w != 1 the guided combination, for which the
prefix is run twice (codes 1 and 2).

Shapes: pi0_mini's; the prefix is one token longer.
"""

from __future__ import annotations

import torch
from torch import nn

from arfm import config as cfg_io
from arfm.core.flow import euler_integrate
from arfm.policies.pi0_mini import Pi0Mini
from arfm.policies.settings import Pi0MiniConfig, RecapConfig

#: The label column the indicator is computed from, and the observation key of its code.
ADVANTAGE_KEY = "advantage"
INDICATOR_KEY = "recap.indicator"
DROPOUT_DRAW = "recap.dropout_draw"
"""The batch key of the uniform draws [B] that decide each sample's dropout (the training loop's,
from the step's generator: arfm.policies.protocol)."""
NEGATIVE, POSITIVE, DROPPED = 0, 1, 2


def task_thresholds(advantages: torch.Tensor, task_index: torch.Tensor, share: float) -> dict:
    """eps per task: the (1 - ``share``)-quantile of ``advantages`` [N] over each task's frames
    (``task_index`` [N]), as {task: float}."""
    out = {}
    for task in torch.unique(task_index).tolist():
        values = advantages[task_index == task].double()
        out[int(task)] = float(torch.quantile(values, 1.0 - share))
    return out


class RecapPi0Mini(Pi0Mini):
    """pi0_mini conditioned on RECAP's improvement indicator (see the module docstring).

    Training needs ``batch["advantage"]`` [B] (the label column, which the loop adds) and
    ``batch["task_index"]`` [B], and :meth:`fit_labels` called once with the training selection.
    """

    name = "recap"
    label_columns = (ADVANTAGE_KEY,)
    sample_draws = (DROPOUT_DRAW,)

    def __init__(self, config: Pi0MiniConfig, recap: RecapConfig | None = None):
        super().__init__(config)
        self.recap = recap or RecapConfig()
        self.indicator_embed = nn.Embedding(3, config.width)
        nn.init.normal_(self.indicator_embed.weight, std=0.02)
        self.thresholds: dict[int, float] | None = None

    def fit_labels(self, columns: dict[str, torch.Tensor], task_index: torch.Tensor) -> None:
        """Set each task's threshold from the training selection's advantages [N]."""
        self.thresholds = task_thresholds(
            columns[ADVANTAGE_KEY], task_index, self.recap.positive_share
        )

    def indicator_codes(self, batch: dict, generator: torch.Generator | None = None):
        """Each training sample's code [B]: 1 where its advantage exceeds its task's threshold,
        else 0, replaced by 2 (dropped) where its uniform draw is below ``recap.dropout``: the
        training loop's ``batch[DROPOUT_DRAW]``, else one drawn from ``generator``."""
        if self.thresholds is None:
            raise RuntimeError(
                "RecapPi0Mini.fit_labels was not called: the indicator's thresholds come from the "
                "training data's advantages"
            )
        task = torch.as_tensor(batch["task_index"]).long().cpu()
        unknown = sorted(set(task.tolist()) - set(self.thresholds))
        if unknown:
            raise KeyError(f"no threshold for task(s) {unknown}: fit_labels saw other tasks")
        eps = torch.tensor([self.thresholds[t] for t in task.tolist()], dtype=torch.float64)
        advantage = torch.as_tensor(batch[ADVANTAGE_KEY]).double().cpu()
        codes = (advantage > eps).long()
        draw = batch.get(DROPOUT_DRAW)
        if draw is None:  # called outside the training loop
            draw = torch.rand(codes.shape, generator=generator)
        dropped = torch.as_tensor(draw).cpu() < self.recap.dropout
        return torch.where(dropped, torch.full_like(codes, DROPPED), codes)

    def embed_prefix(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """pi0_mini's prefix and one indicator token (``obs["recap.indicator"]`` [B] or a code;
        1, an improvement, when absent)."""
        tokens, valid = super().embed_prefix(obs)
        b, device = tokens.shape[0], tokens.device
        code = torch.as_tensor(obs.get(INDICATOR_KEY, POSITIVE), device=device).long()
        code = code.expand(b) if code.dim() == 0 else code
        token = self.indicator_embed(code)[:, None] + self.type_embed[1]
        ones = torch.ones(b, 1, dtype=torch.bool, device=device)
        return torch.cat([tokens, token], dim=1), torch.cat([valid, ones], dim=1)

    def per_sample_loss(self, batch: dict, noise=None, time=None) -> torch.Tensor:
        """pi0_mini's flow loss [B], each sample conditioned on its (maybe dropped) indicator."""
        return super().per_sample_loss(
            {**batch, INDICATOR_KEY: self.indicator_codes(batch)}, noise=noise, time=time
        )

    @torch.no_grad()
    def sample_actions(
        self,
        obs: dict,
        num_steps: int | None = None,
        noise=None,
        indicator: int = POSITIVE,
        guidance: float | None = None,
    ) -> torch.Tensor:
        """Action chunks [B, H, D_a] in the dataset's units, conditioned on ``indicator`` (1:
        improvement), guided with weight ``guidance`` (``recap.guidance`` when None)."""
        c = self.config
        w = self.recap.guidance if guidance is None else float(guidance)
        prefix, valid = self.embed_prefix({**obs, INDICATOR_KEY: indicator})
        cache = self.run_prefix(prefix, valid)
        field = self.velocity_field(cache, valid)
        if w != 1:
            u_prefix, u_valid = self.embed_prefix({**obs, INDICATOR_KEY: DROPPED})
            field = self.guided_field(
                field, self.velocity_field(self.run_prefix(u_prefix, u_valid), u_valid), w
            )
        if noise is None:
            noise = torch.randn(prefix.shape[0], c.horizon, c.action_dim, device=prefix.device)
        x0 = euler_integrate(field, noise.to(prefix.dtype), num_steps or c.num_inference_steps)
        return self.normalizer.unnormalize("action", x0.float())

    @staticmethod
    def guided_field(conditional, unconditional, w: float):
        """Classifier-free guidance: v(x, t) = v_u + w (v_c - v_u)."""

        def field(x, t):
            v_u = unconditional(x, t)
            return v_u + w * (conditional(x, t) - v_u)

        return field

    def pretrained_config(self) -> dict:
        return {**super().pretrained_config(), "recap": cfg_io.to_dict(self.recap)}

    @classmethod
    def from_config(cls, payload: dict) -> RecapPi0Mini:
        return cls(
            cfg_io.from_dict(Pi0MiniConfig, payload["config"]),
            cfg_io.from_dict(RecapConfig, payload["recap"]),
        )
