"""Which dataset keys feed which reward components, and the labeller's work on one episode.

Keys (docs/rewards.md, "Which keys feed which component"): a dataset of a known layout
(Meta-World as written by ``arfm collect``, LIBERO as ported to LeRobot) gets that layout's keys;
any other dataset gets them from its ``meta/info.json`` features: cameras are the image and video
features, the wrist camera the first one named like one (:data:`WRIST_WORDS`), the main camera
the first other one (one named like :data:`MAIN_WORDS` first), joints ``observation.joints``
else ``observation.state``, the gripper the action dimensions named ``gripper``.

This is the part of labelling that runs in the worker processes; it imports no torch, so that a
spawned worker starts in a fraction of a second.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from arfm.data.episodes import DatasetError, DatasetMeta, open_dataset, read_columns, read_episode
from arfm.rewards.components import COMPONENTS
from arfm.rewards.config import LabelConfig
from arfm.rewards.episode import EpisodeInputs, done_frame, label_episode
from arfm.rewards.segmentation import GripperRule, gripper_range

if TYPE_CHECKING:  # the worker needs no scipy: profiles are only passed through
    from arfm.rewards.profiles import Collection

ACTION_KEY = "action"
STATE_KEY = "observation.state"
JOINTS_KEY = "observation.joints"
SUCCESS_KEY = "next.success"
PROFILE_KEY = "corruption_profile"
MIN_EPISODE_LENGTH = 3  # the acceleration terms difference three frames

WRIST_WORDS = ("wrist", "gripper", "hand")
"""A camera whose name (the key's last dotted part) contains one of these is a wrist camera
(anywhere in it: cam_rightwrist, handeye)."""
MAIN_WORDS = ("front", "main", "top", "agentview", "high", "overhead", "scene", "image")
"""Names of third-person views: the main camera is the first non-wrist camera with a word of
its name (:func:`_word_start`) that starts with one of these (top_down, frontview, cameraFront;
not laptop or desktop)."""
GRIPPER_WORD = "gripper"
MAX_GRIPPERS = 2
"""More action names with "gripper" than this are a pose (gripper_x, ...), not gripper commands."""
# Columns LeRobot and arfm write that are no input of any component.
BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index", PROFILE_KEY)
ROLES = ("camera_main", "camera_wrist", "joints", "success")


@dataclass(frozen=True)
class Layout:
    """Default keys of a dataset family; the first candidate present wins."""

    name: str
    camera_main: tuple[str, ...]
    camera_wrist: tuple[str, ...]
    joints: tuple[str, ...]
    gripper_threshold: float | None = None
    """The family's own gripper convention (closed above it), which ``auto`` uses; None =
    measured on the data (:func:`arfm.rewards.segmentation.gripper_midpoint`)."""
    state_only: tuple[str, ...] = ()
    """Features that together mark the family in a dataset without its cameras."""


LAYOUTS: tuple[Layout, ...] = (
    Layout(
        "metaworld",
        camera_main=("observation.images.corner",),
        camera_wrist=("observation.images.gripperPOV",),
        joints=(JOINTS_KEY,),
        gripper_threshold=0.0,
        state_only=(JOINTS_KEY, "observation.environment_state"),  # arfm collect --images false
    ),
    # LeRobot's LIBERO env and HuggingFaceVLA/libero name the wrist view image2; other ports
    # call it wrist_image.
    Layout(
        "libero",
        camera_main=("observation.images.image",),
        camera_wrist=("observation.images.image2", "observation.images.wrist_image"),
        joints=(STATE_KEY,),
        gripper_threshold=0.0,
    ),
)
# Both command the gripper in [-1, 1], closed above 0. The data's midpoint is 0 too on a mixed
# collection, but not on one of a task whose gripper never moves: corruption noise then skews
# the range of a command held at -1 or 1 (docs/rewards.md, "Gripper threshold").
GENERIC_LAYOUT = Layout("generic", (), (), ())
"""Any other dataset: keys from its features (:func:`generic_keys`)."""


@dataclass(frozen=True)
class ResolvedInputs:
    """The dataset keys labelling reads, why each was chosen, and why each left-out component is
    left out."""

    layout: str
    camera_main: str | None
    camera_wrist: str | None
    joints: str | None
    state: str | None
    """Checked for NaN and inf (it is the policy's input), not used by a component otherwise."""
    success: str | None
    """``collection``, ``all``, ``file`` (--success_file), a dataset column, or None (no success
    component)."""
    profile: str | None
    """The per-frame corruption profile column, when the dataset has one."""
    success_time: str | None
    """The per-frame success column (next.success) that dates a success, when the dataset has one."""
    gripper: GripperRule
    """The action dimensions of the gripper commands (non-negative) and their thresholds."""
    missing: Mapping[str, str]
    """Left-out component -> reason."""
    why: Mapping[str, str]
    """Input role (camera_main, camera_wrist, joints, gripper, gripper_threshold, success) -> why
    it is fed by its key, or why it has none."""
    fixes: Mapping[str, str]
    """Role without a key -> the options that would give it one ("" where the data has none)."""
    gripper_names: tuple[str | None, ...] = ()
    """The action names of the gripper dimensions, where meta/info.json names them."""
    success_file: str | None = None
    unused_cameras: tuple[str, ...] = ()
    """Cameras of the dataset that feed no component."""

    @property
    def gripper_dim(self) -> int:
        return self.gripper.dims[0]

    def columns(self) -> list[str]:
        """The dataset columns an episode is read with."""
        keys = [ACTION_KEY, "frame_index", "task_index", self.state, self.joints]
        keys += [self.camera_main, self.camera_wrist, self.profile, self.success_time]
        if self.success not in (None, "collection", "all", "file"):
            keys.append(self.success)
        return list(dict.fromkeys(k for k in keys if k is not None))

    def as_dict(self) -> dict:
        return {
            "layout": self.layout,
            "camera_main": self.camera_main,
            "camera_wrist": self.camera_wrist,
            "joints": self.joints,
            "state": self.state,
            "action": ACTION_KEY,
            "success": self.success,
            "success_file": self.success_file,
            "corruption_profile": self.profile,
            "success_time": self.success_time,
            "gripper_dim": self.gripper_dim,
            "gripper_dims": list(self.gripper.dims),
            "gripper_names": list(self.gripper_names),
            "gripper_threshold": self.gripper.thresholds[0],
            "gripper_thresholds": list(self.gripper.thresholds),
            "why": dict(self.why),
        }

    def describe(self) -> list[str]:
        """What feeds what and why, one line per role (what ``arfm label`` prints first)."""
        known = self.layout != GENERIC_LAYOUT.name
        head = f"the {self.layout} layout" if known else "keys found in meta/info.json"
        names = self.gripper_names or (None,) * len(self.gripper.dims)
        rows = [(role, getattr(self, role) or "-", self.why[role]) for role in ROLES[:3]]
        rows += [
            (
                "gripper",
                ", ".join(
                    f"action[{d}]" + (f" {n!r}" if n else "")
                    for d, n in zip(self.gripper.dims, names, strict=True)
                ),
                self.why["gripper"],
            ),
            (
                "closed above",
                ", ".join(f"{t:.4g}" for t in self.gripper.thresholds),
                self.why["gripper_threshold"],
            ),
            ("success", self.success or "-", self.why["success"]),
        ]
        if self.unused_cameras:
            rows.append(("unused", ", ".join(self.unused_cameras), "the reward has two cameras"))
        width = max(len(r[1]) for r in rows)
        return [f"inputs, from {head}"] + [f"  {a:<13} {b:<{width}}  {c}" for a, b, c in rows]

    def warning(self) -> str | None:
        """The block that lists each left-out component and the option that would provide it;
        None when every component is used."""
        if not self.missing:
            return None
        n = len(COMPONENTS)
        lines = [
            f"warning: {len(self.missing)} of {n} reward components left out "
            "(their weight is not given to the others)"
        ]
        for role in ROLES:
            names = [c.name for c in COMPONENTS if c.needs == role and c.name in self.missing]
            if not names:
                continue
            fix = self.fixes.get(role) or "the dataset has no input for it"
            lines.append(f"  {', '.join(names)}: {self.why[role]}")
            lines.append(f"    -> {fix}")
        return "\n".join(lines)

    def sees_no_observation(self) -> bool:
        """Whether no camera and no joint component is used (the floor of ``arfm label``)."""
        return self.camera_main is None and self.camera_wrist is None and self.joints is None


def detect_layout(meta: DatasetMeta) -> Layout:
    """The first layout of :data:`LAYOUTS` whose main camera the dataset has and none but its
    cameras, else the first whose state-only marks a camera-less dataset has, else generic.

    Every camera must be the layout's: a key name alone is too common to mark a family (an
    SO-100 set converted with its front view named ``image`` and a ``wrist`` camera is not
    LIBERO, and LIBERO's conventions would drop its wrist camera and fix its gripper's
    threshold at 0)."""
    present = set(cameras(meta))
    for layout in LAYOUTS:
        own = set(layout.camera_main) | set(layout.camera_wrist)
        if present & set(layout.camera_main) and present <= own:
            return layout
    if not cameras(meta):
        for layout in LAYOUTS:
            if layout.state_only and all(k in meta.features for k in layout.state_only):
                return layout
    return GENERIC_LAYOUT


def _name(key: str) -> str:
    """A key's own name, the part after its last dot: observation.images.cam_high -> cam_high."""
    return key.rsplit(".", 1)[-1].lower()


def _word(key: str, words: Sequence[str]) -> str | None:
    """The first of ``words`` that the key's name contains."""
    return next((w for w in words if w in _name(key)), None)


def _word_start(key: str, words: Sequence[str]) -> str | None:
    """The first of ``words`` that a word of the key's name starts with, read on across the
    words that follow it: the name split at anything not a letter or digit and before a capital
    that starts a word (cam_high, topDown, RGBFront -> cam/high, top/down, rgb/front; agentView
    starts agentview)."""
    name = key.rsplit(".", 1)[-1]
    parts = [p.lower() for p in re.findall(r"[A-Z]+(?![a-z])|[A-Z]?[a-z0-9]+", name)]
    tails = ["".join(parts[i:]) for i in range(len(parts))]  # agentView -> agentview, view
    return next((w for w in words if any(tail.startswith(w) for tail in tails)), None)


def is_flag(spec: Mapping) -> bool:
    """Whether a feature holds one bool or number per frame (shape [] or [1]): what a success
    column is (LeRobot's ``next.success`` is bool [1])."""
    shape = tuple(spec.get("shape") or ())
    numeric = spec["dtype"] not in ("image", "video", "string")
    return numeric and int(np.prod(shape, dtype=np.int64)) == 1


def _is_vector(spec: Mapping) -> bool:
    return spec["dtype"] not in ("image", "video", "string", "bool") and len(spec["shape"]) == 1


def is_depth_map(spec: Mapping) -> bool:
    """Whether an image or video feature holds depth, not colour: LeRobot marks it with
    ``is_depth_map`` in the feature's ``info`` (``video.is_depth_map`` in older datasets, in
    ``info`` or ``video_info``)."""
    info = spec.get("info") or {}
    video_info = spec.get("video_info") or {}
    return bool(
        info.get("is_depth_map")
        or info.get("video.is_depth_map")
        or video_info.get("video.is_depth_map")
    )


def cameras(meta: DatasetMeta) -> list[str]:
    """The colour camera keys (image and video features that are not depth maps) in
    meta/info.json's order: the reward's similarities compare RGB frames."""
    return [
        k
        for k, f in meta.features.items()
        if f["dtype"] in ("image", "video") and not is_depth_map(f)
    ]


def vector_keys(meta: DatasetMeta) -> list[str]:
    """Observation-like [D] features that could stand for joints (not action, next.* or
    bookkeeping), in meta/info.json's order."""
    return [
        k
        for k, f in meta.features.items()
        if _is_vector(f) and k != ACTION_KEY and not k.startswith("next.") and k not in BOOKKEEPING
    ]


def feature_names(spec: Mapping) -> list[str] | None:
    """The per-dimension names of a [D] feature, from LeRobot's spellings of ``names``: a list,
    a list holding one list, or a dict of one list ({"motors": [...]}); None where there are
    none, or not D of them."""
    names = spec.get("names")
    if isinstance(names, Mapping):
        names = next(iter(names.values())) if len(names) == 1 else None
    if isinstance(names, list) and len(names) == 1 and isinstance(names[0], list):
        names = names[0]
    if not isinstance(names, list) or len(names) != int(spec["shape"][0]):
        return None
    return [str(n) for n in names]


def generic_keys(meta: DatasetMeta, taken: Sequence[str] = ()) -> dict[str, tuple[str | None, str]]:
    """role -> (key or None, why) for camera_main, camera_wrist and joints, from the features.

    ``taken``: camera keys the user gave to a role, which no other role gets."""
    cams = [k for k in cameras(meta) if k not in taken]
    out = {}
    wrist = next((k for k in cams if _word(k, WRIST_WORDS)), None)
    words = "/".join(WRIST_WORDS)
    if wrist is not None:
        out["camera_wrist"] = (
            wrist,
            f"first camera whose name contains {_word(wrist, WRIST_WORDS)!r}",
        )
    else:
        out["camera_wrist"] = (None, f"no camera named like a wrist camera ({words})")
    others = [k for k in cams if not _word(k, WRIST_WORDS)]
    main = next((k for k in others if _word_start(k, MAIN_WORDS)), None)
    if main is not None:
        word = _word_start(main, MAIN_WORDS)
        why = f"first camera not named {words} with a word of its name starting {word!r}"
        out["camera_main"] = (main, why)
    elif others:
        out["camera_main"] = (others[0], f"first camera not named {words}")
    elif cams:
        out["camera_main"] = (None, f"every camera is named like a wrist camera ({words})")
    else:
        out["camera_main"] = (None, "the dataset has no camera (image or video feature)")
    for key, why in (
        (JOINTS_KEY, f"{JOINTS_KEY} is a [D] vector"),
        (STATE_KEY, f"no {JOINTS_KEY}; {STATE_KEY} is a [D] vector"),
    ):
        if key in meta.features and _is_vector(meta.features[key]):
            out["joints"] = (key, why)
            break
    else:
        out["joints"] = (
            None,
            f"the dataset has neither {JOINTS_KEY} nor {STATE_KEY} as a [D] vector",
        )
    return out


def layout_keys(meta: DatasetMeta, layout: Layout) -> dict[str, tuple[str | None, str]]:
    """role -> (key or None, why): the layout's first candidate present."""
    out = {}
    for role in ("camera_main", "camera_wrist", "joints"):
        candidates = getattr(layout, role)
        key = next((k for k in candidates if k in meta.features), None)
        shown = ", ".join(candidates)
        missing = f"the dataset has no {role} key of the {layout.name} layout ({shown})"
        out[role] = (key, f"{layout.name} layout") if key is not None else (None, missing)
    return out


def _resolve_key(
    meta: DatasetMeta,
    option: str,
    requested: str | None,
    found: tuple[str | None, str],
    camera: bool,
) -> tuple[str | None, str]:
    """(key or None, why) for one input role; raises on an unknown or unfit key."""
    if requested is None:
        return None, f"disabled by --{option} none"
    if requested == "auto":
        return found
    if requested not in meta.features:
        raise DatasetError(
            f"--{option}: unknown key {requested!r}; the dataset has {sorted(meta.features)}"
        )
    dtype = meta.features[requested]["dtype"]
    if camera and dtype not in ("image", "video"):
        raise DatasetError(f"--{option}: key {requested!r} is not a camera (dtype {dtype})")
    if camera and is_depth_map(meta.features[requested]):
        raise DatasetError(
            f"--{option}: key {requested!r} is a depth map; the reward compares colour frames, "
            f"so give a colour camera: {', '.join(cameras(meta)) or 'the dataset has none'}"
        )
    if not camera and (
        dtype in ("image", "video", "string") or len(meta.features[requested]["shape"]) != 1
    ):
        raise DatasetError(f"--{option}: key {requested!r} is not a vector feature [D]")
    return requested, f"--{option}"


def _resolve_success(
    meta: DatasetMeta, cfg: LabelConfig, collection: Collection | None
) -> tuple[str | None, str]:
    """(source or None, why): file, collection, all, or a column."""
    requested = cfg.success
    if cfg.success_file is not None:
        return "file", f"--success_file {cfg.success_file}"
    if requested is None:
        return None, "disabled by --success none"
    if requested == "all":
        return "all", "--success all: every episode successful"
    if requested != "auto":
        if requested not in meta.features:
            raise DatasetError(
                f"--success: unknown key {requested!r}; the dataset has {sorted(meta.features)}"
            )
        if not is_flag(meta.features[requested]):
            spec = meta.features[requested]
            flags = [k for k, f in meta.features.items() if is_flag(f) and k not in BOOKKEEPING]
            raise DatasetError(
                f"--success {requested} is {spec['dtype']} {list(spec.get('shape') or ())}, not "
                "one flag per frame (a bool or number of shape [1]); give such a column "
                f"({', '.join(flags) or 'the dataset has none'}), all, none or --success_file"
            )
        return requested, "--success (an episode succeeds where any frame is true)"
    if collection is not None and all(
        collection.episodes.get(ep.episode_index) is not None
        and collection.episodes[ep.episode_index].success is not None
        for ep in meta.episodes
    ):
        return "collection", "meta/arfm_collection.json records every episode's outcome"
    if SUCCESS_KEY in meta.features:
        return SUCCESS_KEY, f"the {SUCCESS_KEY} column (an episode succeeds where any frame is)"
    return None, (
        f"no success record (no {SUCCESS_KEY} column, no success in meta/arfm_collection.json)"
    )


def named_gripper_dims(spec: Mapping) -> tuple[tuple[int, ...], str]:
    """The ``auto`` gripper dimensions of an action feature, and why: those whose name contains
    "gripper" (one or two: a single arm or a bimanual pair), else the last one."""
    names = feature_names(spec)
    named = [d for d, n in enumerate(names or []) if GRIPPER_WORD in n.lower()]
    if 1 <= len(named) <= MAX_GRIPPERS:
        why = f"action names containing {GRIPPER_WORD!r}"
        if len(named) > 1:
            why += ": either gripper's changes cut the episode"
        return tuple(named), why
    if named:
        why = (
            f"{len(named)} action names contain {GRIPPER_WORD!r}, more than {MAX_GRIPPERS} grippers"
        )
    elif names:
        why = f"no action name contains {GRIPPER_WORD!r}"
    else:
        why = "meta/info.json does not name the action dimensions"
    return (int(spec["shape"][0]) - 1,), f"the last action dimension ({why})"


def _resolve_gripper(
    meta: DatasetMeta, cfg: LabelConfig, layout: Layout
) -> tuple[GripperRule, tuple[str | None, ...], str, str]:
    """The gripper rule, its dimensions' names, why those dimensions, why those thresholds."""
    spec = meta.features[ACTION_KEY]
    action_dim = int(spec["shape"][0])
    names = feature_names(spec)
    seg = cfg.segmentation
    if seg.gripper_dim != "auto":
        if not -action_dim <= seg.gripper_dim < action_dim:
            raise DatasetError(
                f"key {ACTION_KEY!r}: gripper_dim {seg.gripper_dim} is outside its {action_dim} dims"
            )
        dims, why_dims = (seg.gripper_dim % action_dim,), "--segmentation.gripper_dim"
    else:
        dims, why_dims = named_gripper_dims(spec)
    gripper_names = tuple(names[d] if names else None for d in dims)
    if seg.gripper_threshold != "auto":
        rule = GripperRule(dims, (float(seg.gripper_threshold),) * len(dims))
        return rule, gripper_names, why_dims, "--segmentation.gripper_threshold"
    if layout.gripper_threshold is not None:
        rule = GripperRule(dims, (layout.gripper_threshold,) * len(dims))
        return rule, gripper_names, why_dims, f"auto: the {layout.name} layout's convention"
    actions = read_columns(meta, [ACTION_KEY])[ACTION_KEY].reshape(meta.total_frames, -1)
    ranges = [gripper_range(actions[:, d]) for d in dims]
    rule = GripperRule(dims, tuple((lo + hi) / 2.0 for lo, hi in ranges))
    shown = "; ".join(f"{lo:.4g} .. {hi:.4g}" for lo, hi in ranges)
    why = f"auto: midpoint of the 1st and 99th percentiles of the dataset's command ({shown})"
    if any(lo == hi for lo, hi in ranges):
        why += "; a constant command never changes"
    return rule, gripper_names, why_dims, why


def _fixes(meta: DatasetMeta, used: Mapping[str, str | None]) -> dict[str, str]:
    """role -> the options that would feed it, for the roles without a key."""
    fixes = {}
    spare = [k for k in cameras(meta) if k not in (used["camera_main"], used["camera_wrist"])]
    for role in ("camera_main", "camera_wrist"):
        if used[role] is None and spare:
            fixes[role] = f"--{role} KEY, a camera of the dataset: {', '.join(spare)}"
    if used["joints"] is None:
        vectors = vector_keys(meta)
        if vectors:
            fixes["joints"] = f"--joints KEY, a [D] vector of the dataset: {', '.join(vectors)}"
    if used["success"] is None:
        fixes["success"] = (
            "--success all (every episode successful: demonstration-only data), "
            "--success_file FILE (the failed or successful episodes) or --success COLUMN"
        )
    return fixes


def resolve_inputs(
    meta: DatasetMeta, cfg: LabelConfig, collection: Collection | None
) -> ResolvedInputs:
    """Which keys feed which components, and why; raises :class:`DatasetError` on unusable
    inputs. An ``auto`` gripper threshold reads the dataset's actions."""
    if ACTION_KEY not in meta.features:
        raise DatasetError(f"the dataset at {meta.root} has no {ACTION_KEY!r} column")
    layout = detect_layout(meta)
    taken = [k for k in (cfg.camera_main, cfg.camera_wrist) if k not in (None, "auto")]
    found = layout_keys(meta, layout) if layout is not GENERIC_LAYOUT else generic_keys(meta, taken)
    keys, why = {}, {}
    for role in ("camera_main", "camera_wrist", "joints"):
        keys[role], why[role] = _resolve_key(
            meta, role, getattr(cfg, role), found[role], role.startswith("camera")
        )
    keys["success"], why["success"] = _resolve_success(meta, cfg, collection)
    gripper, gripper_names, why["gripper"], why["gripper_threshold"] = _resolve_gripper(
        meta, cfg, layout
    )
    missing = {
        c.name: why[c.needs] for c in COMPONENTS if c.needs in ROLES and keys[c.needs] is None
    }
    return ResolvedInputs(
        layout=layout.name,
        camera_main=keys["camera_main"],
        camera_wrist=keys["camera_wrist"],
        joints=keys["joints"],
        state=STATE_KEY if STATE_KEY in meta.features else None,
        success=keys["success"],
        profile=PROFILE_KEY if PROFILE_KEY in meta.features else None,
        success_time=SUCCESS_KEY if SUCCESS_KEY in meta.features else None,
        gripper=gripper,
        missing=missing,
        why=why,
        fixes=_fixes(meta, keys),
        gripper_names=gripper_names,
        success_file=cfg.success_file,
        unused_cameras=tuple(
            k for k in cameras(meta) if k not in (keys["camera_main"], keys["camera_wrist"])
        ),
    )


def floor_error(inputs: ResolvedInputs) -> str:
    """The message of a run stopped at the floor: the reward would see no observation."""
    used = [c.name for c in COMPONENTS if c.name not in inputs.missing]
    fixes = [
        inputs.fixes[r] for r in ("camera_main", "camera_wrist", "joints") if r in inputs.fixes
    ]
    fix = (
        f"Give one with {'; or '.join(fixes)}. "
        if fixes
        else "The dataset has no camera or [D] vector to give. "
    )
    return (
        f"the reward would see no observation: no camera and no joint component "
        f"(camera_main: {inputs.why['camera_main']}; camera_wrist: {inputs.why['camera_wrist']}; "
        f"joints: {inputs.why['joints']}). {fix}To label with {', '.join(used)} only, pass "
        "--allow_missing true."
    )


SUCCESS_FILE_LISTS = ("failed", "successful")


def read_success_file(path: str | Path, meta: DatasetMeta) -> dict[int, bool]:
    """episode_index -> success from a --success_file (docs/rewards.md): a JSON object with a
    list "failed" (every other episode successful), "successful" (every other episode failed),
    or both (together naming every episode once). Raises :class:`DatasetError`, naming the
    episodes, for indices the dataset does not have."""
    path = Path(path)
    shape = '{"failed": [3, 7]}, {"successful": [0, 1, 2]} or both lists'
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(f"--success_file {path}: no such file") from None
    except (ValueError, OSError) as err:
        raise DatasetError(f"--success_file {path}: not a JSON file ({err})") from None
    if (
        not isinstance(data, dict)
        or not data
        or set(data) - set(SUCCESS_FILE_LISTS)
        or not all(
            isinstance(v, list) and all(isinstance(i, int) and not isinstance(i, bool) for i in v)
            for v in data.values()
        )
    ):
        raise DatasetError(
            f"--success_file {path}: expected a JSON object of episode-index lists, {shape}"
        )
    episodes = [ep.episode_index for ep in meta.episodes]
    known = set(episodes)
    unknown = sorted({i for v in data.values() for i in v} - known)
    if unknown:
        raise DatasetError(
            f"--success_file {path}: episode(s) {unknown} not in the dataset (its episodes are "
            f"{min(episodes)}..{max(episodes)}, {len(episodes)} in all)"
        )
    failed, successful = set(data.get("failed", ())), set(data.get("successful", ()))
    if "failed" in data and "successful" in data:
        both, neither = sorted(failed & successful), sorted(known - failed - successful)
        if both or neither:
            raise DatasetError(
                f"--success_file {path}: with both lists every episode must be in exactly one "
                f"(in both: {both}; in neither: {neither})"
            )
    if "failed" in data:
        return {e: e not in failed for e in episodes}
    return {e: e in successful for e in episodes}


@dataclass(frozen=True, eq=False)
class EpisodeLabels:
    """The labels of one episode of T frames, as a worker returns them."""

    episode_index: int
    index: np.ndarray
    """[T] global frame indices."""
    frame_index: np.ndarray
    task_index: np.ndarray
    segment: np.ndarray
    """[T] 1-based sub-goal segment."""
    n_segments: int
    components: Mapping[str, np.ndarray]
    """Component -> [T] float64, table order."""
    success: bool | None
    profile: int | None
    """The episode's corruption profile (first frame's), when the dataset has the column."""
    done_frame: int | None = None
    """The first frame from which the task is done; None for an episode that is not successful."""


def _check_finite(arrays: Mapping[str, np.ndarray], keys: Sequence[str], episode: int) -> None:
    for key in keys:
        values = np.asarray(arrays[key], dtype=np.float64)
        bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            frame = int(np.flatnonzero(bad)[0])
            raise DatasetError(
                f"episode {episode}, key {key!r}: NaN or inf at frame {frame} "
                f"({int(bad.sum())} frame(s) affected)"
            )


def label_one_episode(
    meta: DatasetMeta,
    inputs: ResolvedInputs,
    cfg: LabelConfig,
    recorded_success: Mapping[int, bool] | None,
    episode_index: int,
) -> EpisodeLabels:
    """Read, check and label one episode of the dataset."""
    arrays = read_episode(meta, episode_index, inputs.columns())
    n = len(arrays["index"])
    if n < MIN_EPISODE_LENGTH:
        raise DatasetError(
            f"episode {episode_index}: {n} frame(s); labelling needs at least {MIN_EPISODE_LENGTH}"
        )
    checked = dict.fromkeys(k for k in (ACTION_KEY, inputs.state, inputs.joints) if k)
    _check_finite(arrays, list(checked), episode_index)
    if inputs.success in ("collection", "file"):
        success = recorded_success[episode_index]
    elif inputs.success == "all":
        success = True
    elif inputs.success is not None:
        success = bool(np.any(np.asarray(arrays[inputs.success]) > 0))
    else:
        success = None
    success_frame = None
    if success and inputs.success_time is not None:
        hits = np.flatnonzero(np.asarray(arrays[inputs.success_time]).reshape(n, -1)[:, 0] > 0)
        success_frame = int(hits[0]) if len(hits) else None
    episode = EpisodeInputs(
        actions=arrays[ACTION_KEY],
        joints=arrays[inputs.joints] if inputs.joints else None,
        camera_main=arrays[inputs.camera_main] if inputs.camera_main else None,
        camera_wrist=arrays[inputs.camera_wrist] if inputs.camera_wrist else None,
        success=success,
        success_frame=success_frame,
    )
    components, seg = label_episode(episode, meta.fps, cfg.reward, cfg.segmentation, inputs.gripper)
    profile = (
        int(np.asarray(arrays[inputs.profile]).reshape(n, -1)[0, 0]) if inputs.profile else None
    )
    return EpisodeLabels(
        episode_index=episode_index,
        index=arrays["index"].astype(np.int64),
        frame_index=np.asarray(arrays["frame_index"]).reshape(n).astype(np.int64),
        task_index=np.asarray(arrays["task_index"]).reshape(n).astype(np.int64),
        segment=seg.segment,
        n_segments=seg.n_segments,
        components=components,
        success=success,
        profile=profile,
        done_frame=done_frame(episode),
    )


# A worker process's copy of what every job needs, set once by the pool's initializer.
_WORKER: dict = {}


def init_worker(
    root: str, inputs: ResolvedInputs, cfg: LabelConfig, recorded_success: Mapping[int, bool] | None
) -> None:
    import cv2

    from arfm.threads import worker_threads

    # One process per core already; OpenCV's and PyTorch's own threads would only compete.
    cv2.setNumThreads(1)
    worker_threads()
    _WORKER.update(
        meta=open_dataset(root), inputs=inputs, cfg=cfg, recorded_success=recorded_success
    )


def worker_job(episode_index: int) -> EpisodeLabels:
    w = _WORKER
    return label_one_episode(w["meta"], w["inputs"], w["cfg"], w["recorded_success"], episode_index)
