"""Models and datasets named by a Hugging Face hub id, found in the local caches, never downloaded.

``--policy.path lerobot/smolvla_base`` and ``--dataset.repo_id lerobot/libero`` are spelled as in
``lerobot-train``, which downloads what is missing. arfm runs offline: an id resolves to a folder
already on disk, or the error names the folders looked in and the ``hf download`` command that
fetches it.

    a model   an existing folder of that name, else the hub cache's snapshot
              $HF_HUB_CACHE/models--ORG--NAME/snapshots/<commit>/ (refs/main names it)
    a dataset $HF_LEROBOT_HOME/ORG/NAME (where LeRobot keeps local datasets), else a snapshot in
              LeRobot's own download cache $HF_LEROBOT_HOME/hub (revision v3.0, the dataset format
              LeRobot 0.6.1 reads, or main), else one in $HF_HUB_CACHE

The locations are read from the environment at each call, as ``huggingface_hub`` and LeRobot read
it at import: HF_HOME (default ~/.cache/huggingface, or $XDG_CACHE_HOME/huggingface),
HF_HUB_CACHE (HF_HOME/hub), HF_LEROBOT_HOME (HF_HOME/lerobot).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

#: The dataset revision LeRobot 0.6.1 downloads (lerobot.datasets.dataset_metadata.CODEBASE_VERSION).
LEROBOT_DATASET_REVISION = "v3.0"


def _env_path(name: str, default: str) -> Path:
    return Path(os.path.expandvars(os.path.expanduser(os.getenv(name, default))))


def hf_home() -> Path:
    xdg = os.getenv("XDG_CACHE_HOME", os.path.join(os.path.expanduser("~"), ".cache"))
    return _env_path("HF_HOME", os.path.join(xdg, "huggingface"))


def hub_cache() -> Path:
    fallback = os.getenv("HUGGINGFACE_HUB_CACHE", str(hf_home() / "hub"))
    return _env_path("HF_HUB_CACHE", fallback)


def lerobot_home() -> Path:
    return _env_path("HF_LEROBOT_HOME", str(hf_home() / "lerobot"))


def _cache_folder(cache: Path, repo_id: str, repo_type: str) -> Path:
    return cache / f"{repo_type}s--{repo_id.replace('/', '--')}"


def cached_snapshot(
    repo_id: str, repo_type: str, cache: Path, revisions: tuple[str | None, ...] = (None,)
) -> Path | None:
    """The snapshot folder of ``repo_id`` in the hub cache ``cache`` at the first of
    ``revisions`` it holds (None: the default branch), or None; nothing goes to the network."""
    from huggingface_hub import snapshot_download

    for revision in revisions:
        try:
            folder = snapshot_download(
                repo_id,
                repo_type=repo_type,
                revision=revision,
                cache_dir=str(cache),
                local_files_only=True,
            )
        except (OSError, ValueError):  # not cached, incomplete, or not a valid id at all
            continue
        return Path(folder)
    return None


def resolve_model(path: str) -> Path:
    """``path`` as an absolute folder: itself when it is one, else the cached snapshot of the
    hub model of that id. FileNotFoundError names what was looked for and how to fetch it."""
    folder = Path(path).expanduser()
    if folder.is_dir():
        return Path(os.path.abspath(folder))
    cache = hub_cache()
    snapshot = cached_snapshot(path, "model", cache)
    if snapshot is not None:
        return snapshot
    raise FileNotFoundError(
        f"{path} is neither a folder nor a model in the local Hugging Face cache (looked for "
        f"{_cache_folder(cache, path, 'model')}); arfm does not download: fetch it first with "
        f"`hf download {path}` (into that cache), or `hf download {path} --local-dir DIR` and "
        "pass DIR"
    )


def resolve_dataset(repo_id: str) -> Path:
    """The local folder of the LeRobot dataset ``repo_id`` (see the module docstring), absolute.
    FileNotFoundError names the folders looked in and how to fetch it."""
    local = lerobot_home() / repo_id
    if (local / "meta" / "info.json").is_file():
        return Path(os.path.abspath(local))
    caches = (
        (lerobot_home() / "hub", (LEROBOT_DATASET_REVISION, None)),
        (hub_cache(), (None, LEROBOT_DATASET_REVISION)),
    )
    for cache, revisions in caches:
        snapshot = cached_snapshot(repo_id, "dataset", cache, revisions)
        if snapshot is not None and (snapshot / "meta" / "info.json").is_file():
            return snapshot
    looked = ", ".join(
        [str(local), *(str(_cache_folder(cache, repo_id, "dataset")) for cache, _ in caches)]
    )
    raise FileNotFoundError(
        f"--dataset.repo_id {repo_id}: no local copy of this dataset (looked in {looked}); arfm "
        f"does not download: fetch it first with `hf download {repo_id} --repo-type dataset "
        f"--local-dir {local}`, or pass its folder as --dataset.root DIR"
    )


@dataclass(frozen=True)
class DatasetSource:
    """A dataset named on the command line as lerobot-train names it (``--dataset.root``,
    ``--dataset.repo_id``)."""

    root: str = ""
    """Root folder of the LeRobotDataset v3.0 (the one holding meta/info.json), as lerobot-train's --dataset.root; --dataset is a shorter spelling."""
    repo_id: str = ""
    """The dataset's hub id, as lerobot-train names it; without --dataset.root it is found offline in $HF_LEROBOT_HOME/ID or a hub cache (never downloaded)."""

    def path(self) -> Path:
        """The root folder: ``root``, else where ``repo_id`` is on disk (:func:`resolve_dataset`)."""
        if self.root:
            return Path(self.root)
        if not self.repo_id:
            raise ValueError("give --dataset.root DIR (or --dataset.repo_id ID of a local dataset)")
        return resolve_dataset(self.repo_id)
