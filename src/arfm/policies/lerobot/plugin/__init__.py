"""ARFM inside ``lerobot-train``: a LeRobot policy plugin (policy types arfm_pi0, arfm_pi05,
arfm_smolvla).

LeRobot's sample-weighting hook asks for the weights *before* the forward pass, from the batch
alone; ARFM's alpha* needs the batch's per-sample losses (their variance, Algorithm 1), so the
hook cannot express it. A policy plugin can: these policies are LeRobot's own pi0 / pi05 /
smolvla with one method overridden, ``forward``, which computes the masked per-sample losses,
the objective's weights from them and the advantages (looked up by ``batch["index"]`` in the
dataset's ``arfm_labels.parquet``), and returns the weighted loss. Everything else — data
loading, optimiser presets, accelerate, checkpoints — is lerobot-train's::

    lerobot-train --policy.discover_packages_path=arfm.policies.lerobot.plugin \\
        --policy.type=arfm_pi0 --policy.arfm.labels=DATA_ROOT \\
        --dataset.repo_id=local/mydata --dataset.root=DATA_ROOT ...

To start from a pretrained checkpoint, ``arfm lerobot-plugin SRC DST`` writes a copy of SRC whose
``config.json`` names the plugin type (the weights are linked, not copied); then pass
``--policy.path=DST``.
"""

from arfm.policies.lerobot.plugin.configuration_arfm import (
    ArfmPI0Config,
    ArfmPI05Config,
    ArfmSmolVLAConfig,
    PluginObjective,
    convert,
)

__all__ = [
    "ArfmPI0Config",
    "ArfmPI05Config",
    "ArfmSmolVLAConfig",
    "PluginObjective",
    "convert",
]
