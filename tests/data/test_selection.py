"""Selections of training episodes by recorded corruption profile (the fm_oracle reference)."""

import dataclasses
import json

import pytest

from arfm.data.chunks import FrameStore, Selection, episode_profiles
from arfm.data.episodes import open_dataset
from arfm.objectives.registry import ORACLE_PROFILES
from arfm.train.config import TrainConfig
from tests.data.builders import PROFILES, metaworld_like

KEYS = ["observation.state"]


@pytest.fixture(scope="module")
def profiled(tmp_path_factory):
    """2 tasks x 3 profiles (clean, noisy, very_noisy) x 2 episodes."""
    return metaworld_like(tmp_path_factory.mktemp("sel") / "ds", episodes_per_profile=2, length=12)


def _recorded(root):
    data = json.loads((root / "meta" / "arfm_collection.json").read_text())
    return {e["episode_index"]: e["profile"] for e in data["episodes"]}


def test_profile_selection_keeps_exactly_the_recorded_profiles(profiled):
    recorded = _recorded(profiled)
    store = FrameStore(profiled, KEYS, 4, Selection(profiles=("clean", "noisy")), progress=False)
    expected = sorted(e for e, p in recorded.items() if p in ("clean", "noisy"))
    assert store.episodes == expected
    assert set(store.episode_index.tolist()) == set(expected)
    assert len(expected) == 8  # 2 tasks x 2 profiles x 2 episodes
    names, known = episode_profiles(open_dataset(profiled))
    assert names == recorded and known == {p["name"] for p in PROFILES}


def test_profiles_combine_with_tasks_and_k(profiled):
    # The profile filter applies to the first k of the task (the builder's order per task:
    # clean, noisy, very_noisy, clean, ...): the oracle sees the same k as everyone.
    store = FrameStore(
        profiled, KEYS, 4, Selection(("open the drawer",), 3, ("very_noisy",)), progress=False
    )
    recorded = _recorded(profiled)
    (ep,) = store.episodes
    assert recorded[ep] == "very_noisy" and set(store.task_index.tolist()) == {1}
    both = FrameStore(profiled, KEYS, 4, Selection((), 4, ("clean",)), progress=False)
    assert [recorded[e] for e in both.episodes] == ["clean"] * 4  # 2 of the first 4 per task
    with pytest.raises(ValueError, match="very_noisy among their first 2 for the tasks"):
        FrameStore(profiled, KEYS, 4, Selection((), 2, ("very_noisy",)), progress=False)


def test_unknown_profile_and_empty_task_are_refused(profiled):
    with pytest.raises(ValueError, match="unknown corruption profiles \\['clena'\\]"):
        FrameStore(profiled, KEYS, 4, Selection(profiles=("clena",)), progress=False)


def test_a_dataset_without_recorded_profiles_is_refused(tmp_path):
    root = metaworld_like(tmp_path / "ds", length=12, collection=False)
    with pytest.raises(ValueError, match=r"no recorded corruption profile.*fm_oracle"):
        FrameStore(root, KEYS, 4, Selection(profiles=ORACLE_PROFILES), progress=False)


def test_fm_oracle_trains_on_the_oracle_profiles_only():
    base = TrainConfig()
    oracle = dataclasses.replace(
        base, objective=dataclasses.replace(base.objective, method="fm_oracle")
    )
    assert oracle.profiles == ORACLE_PROFILES == ("clean", "pauses")
    assert base.profiles == ()
    assert oracle.objective.build().name == "fm_oracle"
    assert not oracle.objective.build().needs_advantages
    with pytest.raises(ValueError, match="contradicts"):
        dataclasses.replace(oracle, data=dataclasses.replace(base.data, profiles=("clean",)))


def test_fm_oracle_on_a_dataset_without_pauses_keeps_its_clean_episodes(profiled):
    store = FrameStore(profiled, KEYS, 4, Selection(profiles=ORACLE_PROFILES), progress=False)
    recorded = _recorded(profiled)
    assert {recorded[e] for e in store.episodes} == {"clean"} and len(store.episodes) == 4


def test_a_task_without_oracle_episodes_is_refused(profiled):
    with pytest.raises(ValueError, match="no episode of profile pauses for the tasks"):
        FrameStore(profiled, KEYS, 4, Selection(profiles=("pauses",)), progress=False)
