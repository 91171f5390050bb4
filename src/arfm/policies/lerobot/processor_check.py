"""No code from a LeRobot folder: the processor files' steps checked before LeRobot builds them.

A LeRobot pretrained folder holds its pre- and post-processors as JSON pipelines
(``policy_preprocessor.json``, ...): a list of steps, each named by ``registry_name`` (a step
class registered with LeRobot's ``ProcessorStepRegistry``) or by ``class`` (any
``module.Class`` path, which LeRobot imports and calls with the step's ``config`` as keyword
arguments). The second form runs whatever the file names: ``{"class": "subprocess.Popen",
"config": {"args": "...", "shell": true}}`` is a shell command. So before any LeRobot loader sees a
folder (arfm train --policy.path and --resume, arfm eval, arfm lerobot-plugin), every step of
every pipeline in it must be

- a ``registry_name`` that LeRobot's registry holds once LeRobot's processors and policies (and
  arfm's plugin) are imported, or
- a ``class`` path inside the ``lerobot`` or ``arfm`` packages that is a ``ProcessorStep``
  (imported to check that; those packages' modules are the code arfm already runs),

and anything else is refused with the file and the step, before anything is built from it.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

TRUSTED_PACKAGES = ("lerobot", "arfm")


class UntrustedProcessor(ValueError):
    """A processor file names a step that is neither registered with LeRobot nor LeRobot's or
    arfm's own class; the message names the file and the step."""


def _registry():
    """LeRobot's step registry with every step LeRobot and arfm register on import."""
    from lerobot.processor.pipeline import ProcessorStepRegistry

    # Registration happens on import: LeRobot's processors and its flow policies' own steps.
    importlib.import_module("lerobot.processor")
    for kind in ("pi0", "pi05", "smolvla"):
        importlib.import_module(f"lerobot.policies.{kind}.processor_{kind}")
    return ProcessorStepRegistry


def _is_trusted_class(path: str) -> bool:
    module, _, name = path.rpartition(".")
    if not module or module.split(".")[0] not in TRUSTED_PACKAGES:
        return False
    from lerobot.processor.pipeline import ProcessorStep

    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return False
    return isinstance(cls, type) and issubclass(cls, ProcessorStep)


def check_processors(folder: str | Path) -> None:
    """Raise :class:`UntrustedProcessor` unless every step of every processor pipeline in
    ``folder`` (its ``*.json`` files with a ``steps`` list) is one LeRobot or arfm provides."""
    registry = None
    for path in sorted(Path(folder).glob("*.json")):
        try:
            pipeline = json.loads(path.read_text())
        except ValueError as err:
            raise UntrustedProcessor(f"{path} is not valid JSON ({err})") from None
        if not isinstance(pipeline, dict) or "steps" not in pipeline:
            continue  # config.json, train_config.json, arfm's side files
        steps = pipeline["steps"]
        if not isinstance(steps, list):
            if "processor" not in path.name:
                continue  # lerobot-train's train_config.json: "steps" is the training length
            raise UntrustedProcessor(f"{path}: 'steps' is not a list")
        for i, step in enumerate(steps):
            if not isinstance(step, dict):
                raise UntrustedProcessor(f"{path}: step {i} is not an object")
            if "registry_name" in step:
                registry = registry or _registry()
                try:
                    registry.get(step["registry_name"])
                except KeyError:
                    raise UntrustedProcessor(
                        f"{path}: step {i} names {step['registry_name']!r}, which no LeRobot or "
                        "arfm processor step registers; arfm loads no step it does not know"
                    ) from None
            elif isinstance(step.get("class"), str) and _is_trusted_class(step["class"]):
                continue
            else:
                raise UntrustedProcessor(
                    f"{path}: step {i} is {step.get('class', step)!r}, not a processor step of "
                    "LeRobot or arfm: refused (LeRobot would import and call it, running code "
                    "from the folder); remove the step or replace the file with LeRobot's own"
                )
