"""ReinboT on pi0_mini: return-to-go tokens, an expectile head and a return-conditioned action
expert (docs/training.md, "The ReinboT baseline").

The paper's flow version of ReinboT ("Code Appendix"): learnable tokens spliced into the action
expert regress the return-to-go (RTG) by expectile regression, and a Flamingo-style gate fuses
an encoding of the return into the action tokens, which are trained with the ordinary
flow-matching loss. On pi0_mini:

    prefix  = pi0_mini's [observation tokens | instruction tokens | state token]      L_p tokens
    suffix  = [K RTG query tokens]  and  [H noisy action tokens], both with the expert's weights

Attention (row may attend to column):

                    prefix   RTG tokens   action tokens
    prefix           yes        no            no
    RTG tokens       yes        yes           no
    action tokens    yes        no            yes

The RTG tokens see the observation only, so the predicted return is a function of the observation
(the return reachable from here, not a property of a noisy action), computed once per observation
from the prefix cache, before the Euler steps. The action tokens never attend to the RTG tokens;
the return reaches them through the gated fusion alone:

    z_hat = rtg_head(mean_k rtg_norm(h_k))                      [B]      predicted RTG, normalised
    z     = z_i (training: the sample's labelled return)  |  z_hat (inference)  |  a prompt
    c     = tanh(g) * rtg_encoder(z)                            [B, E]   g a scalar
    action tokens = embed_suffix(x_t, t) + c                    (the same c at every chunk step)

Teacher forcing (``condition_on="label"``, the default). The actions learn p(A | o, z) on the
labelled return of their own sample and are prompted at inference with the predicted
m-expectile, a high return the data supports from this observation: Decision Transformer's
return conditioning with Reinformer's in-distribution maximum return (Zhuang et al., ICML 2024,
by ReinboT's authors) in place of a hand-set target. Fusing the model's own prediction in training
instead (``"prediction"``, the literal reading of the appendix) adds nothing: z_hat is a
deterministic function of the observation the action tokens already see, so the flow loss has
no use for it and learns to ignore it — measured, the gate opened to tanh(g) <= 0.026 in 1000
demo steps and each run trained like fm. Conditioned on the label, the same observation with a
high and a low return asks for different actions, which is what lets the prompt select the
better demonstrations' behaviour.

The conditioning starts as a no-op and opens at once: ``rtg_encoder``'s output layer is
initialised to zero (ControlNet's zero convolutions, DiT's adaLN-Zero), so c = 0 and the policy is
exactly pi0_mini with the same weights, while the gate starts open (``gate_init``, tanh(1) = 0.76)
so that layer gets the flow loss's gradient from the first step. Flamingo's closed gate (g = 0)
with a random encoder is the same no-op, but its one scalar moves about one learning rate per Adam
step, which caps tanh(g) at roughly the summed learning rate of a short run; each of the E^2 + E
weights of the output layer moves that much too, so the conditioning can grow far faster. With g = 0 the policy is pi0_mini whatever the
encoder (tested).

sg, stop-gradient (``detach_rtg``, with ``condition_on="prediction"``): the flow loss does not
train the RTG head. Teacher forcing never feeds z_hat to the actions, so there the head is trained
by its expectile loss alone in any case. ReinboT's head is an estimate of the return, learnt by
expectile regression; with the RTG loss weighted 0.001 against the flow loss's 1, a gradient from
the flow loss would turn z_hat into whatever feature suits the velocity field. (The parameters only
the RTG loss reaches — queries, norm, head — are scaled by AdamW, so its small weight does not slow
them down; the shared expert layers see both losses either way.)

RTG normalisation: z = (G - mean) / std with the mean and standard deviation of the labelled
return-to-go over the training selection, kept in the normaliser (key ``rtg``) beside the state and
action statistics, so a checkpoint is self-contained and the expectile loss, its weight and the
encoder's input do not depend on the units of the reward. :meth:`ReinboTPi0Mini.predict_rtg`
answers and :meth:`ReinboTPi0Mini.sample_actions` takes its ``rtg`` prompt in dataset units.

Shapes: pi0_mini's, and K the number of RTG tokens.
"""

from __future__ import annotations

import torch
from torch import nn

from arfm import config as cfg_io
from arfm.core.flow import euler_integrate, interpolate
from arfm.core.reduce import weighted_loss
from arfm.core.weights import uniform_weights
from arfm.objectives.reinbot import expectile_loss
from arfm.policies.normalize import Normalizer
from arfm.policies.pi0_mini import Pi0Mini, RMSNorm
from arfm.policies.protocol import FlowLoss
from arfm.policies.settings import Pi0MiniConfig, ReinboTConfig

#: The label column (``arfm label``'s return-to-go G_t) and batch key the policy trains on.
RTG_KEY = "rtg"


class ReinboTPi0Mini(Pi0Mini):
    """pi0_mini with ReinboT's return-to-go tokens, expectile head and return-conditioned actions.

    ``forward`` (training) returns the per-sample flow loss [B] and ``extras``: ``aux_loss`` (the
    weighted expectile loss), ``rtg_loss`` (unweighted, normalised units), ``gate`` (tanh g),
    ``cond_rms`` (RMS of the fused c over the RMS of the action tokens it is added to) and
    ``rtg_pred`` (mean predicted z_hat). It needs ``batch["rtg"]`` [B], the labelled G_t.
    """

    name = "reinbot"
    label_columns = (RTG_KEY,)

    def __init__(self, config: Pi0MiniConfig, reinbot: ReinboTConfig | None = None):
        super().__init__(config)
        self.reinbot = reinbot or ReinboTConfig()
        e = config.expert_width
        # The RTG statistics travel with the state/action ones (set from the training data).
        self.normalizer = Normalizer({**config.normalized_keys, RTG_KEY: 1})
        self.rtg_queries = nn.Parameter(torch.randn(self.reinbot.rtg_tokens, e) * 0.02)
        self.rtg_norm = RMSNorm(e)
        self.rtg_head = nn.Linear(e, 1)
        self.rtg_encoder = nn.Sequential(nn.Linear(1, e), nn.SiLU(), nn.Linear(e, e))
        # Zero output layer: c = 0 at initialisation, the policy is pi0_mini (see the module).
        nn.init.zeros_(self.rtg_encoder[2].weight)
        nn.init.zeros_(self.rtg_encoder[2].bias)
        self.rtg_gate = nn.Parameter(torch.tensor(float(self.reinbot.gate_init)))

    # ----------------------------------------------------------------------------- the return
    def rtg_from_cache(self, cache, valid) -> torch.Tensor:
        """z_hat [B]: the predicted return-to-go (normalised) from the prefix keys/values."""
        queries = self.rtg_queries.expand(valid.shape[0], -1, -1)
        h = self.run_suffix(cache, valid, queries)
        return self.rtg_head(self.rtg_norm(h).mean(dim=1)).squeeze(-1)

    def normalized_rtg(self, rtg, batch: int) -> torch.Tensor:
        """Returns in dataset units (a number or [B]) -> z [B], normalised as the training data."""
        g = torch.as_tensor(rtg, device=self.rtg_gate.device).float().reshape(-1, 1)
        return self.normalizer.normalize(RTG_KEY, g.expand(batch, 1)).squeeze(-1)

    def rtg_condition(self, z: torch.Tensor) -> torch.Tensor:
        """c = tanh(g) * rtg_encoder(z) [B, E], added to every action token."""
        return torch.tanh(self.rtg_gate) * self.rtg_encoder(z.float()[:, None])

    def conditioned_velocity(self, cache, valid, tokens, condition) -> torch.Tensor:
        """v [B, H, D_a] of the action tokens [B, H, E] (``embed_suffix``) carrying the fused
        return ``condition`` [B, E]."""
        xs = tokens + condition[:, None]
        return self.action_out(self.final_norm(self.run_suffix(cache, valid, xs)))

    @torch.no_grad()
    def predict_rtg(self, obs: dict) -> torch.Tensor:
        """The return-to-go [B] the policy expects from each observation, in dataset units."""
        prefix, valid = self.embed_prefix(obs)
        z_hat = self.rtg_from_cache(self.run_prefix(prefix, valid), valid)
        return self.normalizer.unnormalize(RTG_KEY, z_hat.float()[:, None]).squeeze(-1)

    # ----------------------------------------------------------------------------- protocol
    def forward(self, batch: dict, noise=None, time=None):
        """Training: the per-sample flow loss [B] and the RTG term with diagnostics (see class)."""
        flow, z_hat, target, condition, tokens = self._flow_and_rtg(batch, noise, time)
        per_sample = expectile_loss(z_hat.float(), target, self.reinbot.expectile)  # [B]
        rtg_loss = weighted_loss(per_sample, uniform_weights(per_sample))
        extras = {
            "aux_loss": self.reinbot.rtg_loss_weight * rtg_loss,
            "rtg_loss": rtg_loss.detach(),
            "gate": torch.tanh(self.rtg_gate).detach(),
            "cond_rms": (condition.detach().square().mean() / tokens.square().mean()).sqrt(),
            "rtg_pred": z_hat.detach().float().mean(),
        }
        return FlowLoss(flow, extras)

    def per_sample_loss(self, batch: dict, noise=None, time=None) -> torch.Tensor:
        """Flow-matching loss per sample [B], the actions conditioned as in training (the
        labelled return under teacher forcing, so ``batch["rtg"]`` is needed)."""
        return self._flow_and_rtg(batch, noise, time)[0]

    def _flow_and_rtg(self, batch, noise, time):
        """Flow loss [B], z_hat [B], the normalised label z [B], the fused c [B, E] and the
        detached action tokens it is added to [B, H, E]."""
        if RTG_KEY not in batch:
            raise KeyError(
                f"ReinboT trains on the labelled return-to-go: the batch needs {RTG_KEY!r} [B] "
                "(the rtg column of `arfm label`'s table)"
            )
        actions, noise, time = self.flow_inputs(batch, noise, time)
        prefix, valid = self.embed_prefix(batch)
        # Prefix first, then the suffix on its cache: the RTG tokens and the actions both read it
        # (the inference path, so training and sampling agree).
        cache = self.run_prefix(prefix, valid)
        z_hat = self.rtg_from_cache(cache, valid)
        target = self.normalized_rtg(batch[RTG_KEY], actions.shape[0])
        if self.reinbot.condition_on == "label":
            fused = target
        else:
            fused = z_hat.detach() if self.reinbot.detach_rtg else z_hat
        condition = self.rtg_condition(fused)
        x_t = interpolate(actions, noise, time)
        tokens = self.embed_suffix(x_t, time)
        v = self.conditioned_velocity(cache, valid, tokens, condition)
        return self.flow_loss(batch, v, actions, noise), z_hat, target, condition, tokens.detach()

    @torch.no_grad()
    def sample_actions(
        self, obs: dict, num_steps: int | None = None, noise=None, rtg=None
    ) -> torch.Tensor:
        """Action chunks [B, H, D_a] in the dataset's units, by Euler from noise (KV-cached),
        conditioned on the return ``rtg`` (dataset units, a number or [B]) or, when None, on the
        return the policy predicts from each observation (its m-expectile)."""
        c = self.config
        prefix, valid = self.embed_prefix(obs)
        cache = self.run_prefix(prefix, valid)
        b = prefix.shape[0]
        z = None if rtg is None else self.normalized_rtg(rtg, b)
        if noise is None:
            noise = torch.randn(b, c.horizon, c.action_dim, device=prefix.device)
        x0 = euler_integrate(
            self.velocity_field(cache, valid, z),
            noise.to(prefix.dtype),
            num_steps or c.num_inference_steps,
        )
        return self.normalizer.unnormalize("action", x0.float())

    def velocity_field(self, cache, valid, z: torch.Tensor | None = None):
        """v(x, t) conditioned on the normalised return z [B], by default the predicted one."""
        condition = self.rtg_condition(self.rtg_from_cache(cache, valid) if z is None else z)
        return lambda x, t: self.conditioned_velocity(
            cache, valid, self.embed_suffix(x, t), condition
        )

    # ----------------------------------------------------------------------------- files
    def pretrained_config(self) -> dict:
        return {**super().pretrained_config(), "reinbot": cfg_io.to_dict(self.reinbot)}

    @classmethod
    def from_config(cls, payload: dict) -> ReinboTPi0Mini:
        return cls(
            cfg_io.from_dict(Pi0MiniConfig, payload["config"]),
            cfg_io.from_dict(ReinboTConfig, payload["reinbot"]),
        )
