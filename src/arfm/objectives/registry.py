"""Every training method, defined once: what it is called, what it builds, where it is available.

    spec = METHODS["arfm"]
    objective = spec.build(objective_config)      # the weights of the per-sample flow losses

``arfm train``, ``arfm demo``, ``arfm bench``, ``arfm lerobot-plugin`` and the ``lerobot-train``
plugin read their method lists, defaults and descriptions from here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from arfm.objectives.base import Objective

ORACLE_PROFILES: tuple[str, ...] = ("clean", "pauses")
"""The demonstrations fm_oracle keeps: the corruption profiles whose experts move as the clean
expert does (pauses only wait), known from the collection record (an oracle no real user has)."""


ADVANTAGE_SAMPLING: tuple[tuple[str, Any], ...] = (
    ("sampling", "advantage"),
    ("sampling_unit", "episode"),
    ("sampling_temperature", "auto"),
)
"""The sampler of the *_adv methods: episodes drawn by their mean advantage, at the temperature
that gives the target effective share of the frames (docs/algorithm.md)."""


@dataclass(frozen=True)
class MethodSpec:
    name: str
    summary: str
    """One line for help texts and reports."""
    build: Callable[[Any], Objective]
    """ObjectiveConfig -> the objective."""
    profiles: tuple[str, ...] = ()
    """Train on these recorded corruption profiles only (fm_oracle)."""
    policy: str = "pi0_mini"
    """The built-in policy it trains: pi0_mini, or a variant of it (reinbot, recap)."""
    lerobot: bool = True
    """Available with LeRobot's policies (arfm train --policy.type lerobot:..., the lerobot-train
    plugin)."""
    plugin: bool = True
    """Available inside lerobot-train (which reads LeRobot's data loader: no profile selection;
    advantage sampling only as data, ``arfm resample``)."""
    data: tuple[tuple[str, Any], ...] = ()
    """DataConfig fields the method sets (advantage sampling), as (name, value) pairs; they
    replace the run's own values of those fields."""
    advantages: bool = True
    """Whether it reads the dataset's labels (``arfm label``): for its weights, its sampler or
    its conditioning."""


# The objectives are built by functions that import their module when called: the registry (its
# names, help texts, defaults) is read by every command's --help, which must not load torch.
def _fm(name: str = "fm") -> Callable[[Any], Objective]:
    def build(c: Any) -> Objective:
        from arfm.objectives.fm import FlowMatching

        return FlowMatching(name=name)

    return build


def _rwr(c: Any) -> Objective:
    from arfm.objectives.rwr import RewardWeightedRegression

    return RewardWeightedRegression(beta=c.rwr.beta)


def _arfm(name: str = "arfm") -> Callable[[Any], Objective]:
    def build(c: Any) -> Objective:
        from arfm.objectives.arfm import AdaptiveReinforcedFlowMatching

        return AdaptiveReinforcedFlowMatching(c.solver, c.arfm.paper_exp_energy, name=name)

    return build


def _reinbot(c: Any) -> Objective:
    from arfm.objectives.reinbot import ReinboTFlowMatching

    return ReinboTFlowMatching()


METHODS: dict[str, MethodSpec] = {
    spec.name: spec
    for spec in (
        MethodSpec("fm", "plain flow matching (pi0): uniform weights", _fm(), advantages=False),
        MethodSpec(
            "fm_oracle",
            "an oracle reference, not a method: fm on the clean and pauses demonstrations only, "
            "selected by the corruption profiles the collector recorded (which no real dataset "
            "records); the room between fm and it is what a quality signal can win",
            _fm("fm_oracle"),
            profiles=ORACLE_PROFILES,
            plugin=False,
            advantages=False,
        ),
        MethodSpec(
            "rwr",
            "reward-weighted regression: softmax(R*/beta) with a fixed temperature beta",
            _rwr,
        ),
        MethodSpec(
            "arfm",
            "ARFM: softmax(alpha* R*), alpha* from Algorithm 1 every step",
            _arfm(),
        ),
        MethodSpec(
            "fm_adv",
            "fm on batches drawn by advantage sampling: each episode in proportion to "
            "exp(mean R* / T), T chosen from the data so that the sampler draws from "
            "--data.sampling_target_share of the frames; uniform weights",
            _fm("fm_adv"),
            plugin=False,
            data=ADVANTAGE_SAMPLING,
        ),
        MethodSpec(
            "arfm_adv",
            "arfm's weights on batches drawn by advantage sampling (as fm_adv)",
            _arfm("arfm_adv"),
            plugin=False,
            data=ADVANTAGE_SAMPLING,
        ),
        MethodSpec(
            "reinbot",
            "ReinboT on the flow model: return-to-go tokens with an expectile head (m = 0.9); "
            "the actions are trained conditioned on the labelled return and prompted with the "
            "predicted one at inference; uniform weights",
            _reinbot,
            policy="reinbot",
            lerobot=False,
            plugin=False,
        ),
        MethodSpec(
            "recap",
            "a RECAP-style baseline (pi*0.6): the actions conditioned on an improvement indicator "
            "1[R* > eps_task] (the top 30% of each task's frames), dropped at random in training, "
            "1 at inference (classifier-free guidance with --objective.recap.guidance w; the default "
            "w = 1 is the conditional model); uniform weights",
            _fm("recap"),
            policy="recap",
            lerobot=False,
            plugin=False,
        ),
    )
}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
"""The built-in methods (:func:`method_names` also lists those registered later)."""
PAPER_METHODS: tuple[str, ...] = ("fm", "fm_oracle", "rwr", "arfm", "reinbot")
"""The paper's comparison (pi0's fm, RWR, ReinboT, ARFM) and the oracle reference."""


def register(spec: MethodSpec) -> None:
    """Add a method: ``arfm train --method``, the bench's and the demo's ``--methods`` and the
    lerobot-train plugin (``plugin=True``) accept it from then on (docs/design.md, "How to add a
    method"). Its name must be new.

    The registry is this process's: a process started afresh (the bench's and the demo's
    trainings with --jobs 2 or more are spawned, lerobot-train is its own) knows the method only
    if it imports the module that registers it, so register at the import of a module those
    processes import too, or add the entry to METHODS here."""
    if spec.name in METHODS:
        raise ValueError(f"a method named {spec.name!r} is registered already")
    METHODS[spec.name] = spec


def method_names(route: str = "train") -> tuple[str, ...]:
    """The registered methods available on ``route``: train (arfm train, bench, demo), lerobot
    (arfm train with a LeRobot policy) or plugin (inside lerobot-train)."""
    if route == "train":
        return tuple(METHODS)
    if route not in ("lerobot", "plugin"):
        raise ValueError(f"route must be train, lerobot or plugin, got {route!r}")
    return tuple(m for m, s in METHODS.items() if getattr(s, route))


def plugin_method_error(option: str, name: str) -> str:
    """The message for ``option`` naming ``name``, which is not a plugin method: the plugin's
    methods, and for a sampler method the way in (its sampler as a resampled dataset)."""
    text = f"{option} must be one of {', '.join(method_names('plugin'))}, got {name!r}"
    spec = METHODS.get(name)
    if spec is not None and dict(spec.data).get("sampling") == "advantage":
        # the objective the sampler method trains with (NAME_adv: NAME), fm for a plugin-less one
        base = name.removesuffix("_adv")
        base = base if base in method_names("plugin") else "fm"
        text += (
            f"; inside lerobot-train {name}'s sampler comes as data: `arfm resample --dataset "
            f"DATA --out DATA-adv`, then {base} on DATA-adv (docs/lerobot.md)"
        )
    return text


def check_methods(names, option: str = "--methods") -> None:
    """Raise ValueError unless ``names`` is a non-empty list of registered methods."""
    unknown = [m for m in names if m not in METHODS]
    if unknown or not names:
        raise ValueError(
            f"{option}: {', '.join(unknown) or 'none given'}; the methods are {', '.join(METHODS)}"
        )


def get_method(name: str) -> MethodSpec:
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; the methods are {', '.join(METHODS)}")
    return METHODS[name]
