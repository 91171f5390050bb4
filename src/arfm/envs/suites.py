"""Task suites of the embedded Meta-World v3 benchmark and a language instruction per task.

Every suite lives in :data:`SUITES`. ``long``, ``goal`` and ``object`` are pairwise disjoint (the
continual-learning protocol trains on them in sequence; their letters L, G, O are the ones of the
stage strings in docs/benchmark.md, after LIBERO-Long/-Goal/-Object); ``long`` is the long-horizon suite of
the few-shot protocol. ``mt10`` is Meta-World's standard MT10 and ``tiny`` two short, easy tasks
for tests. Suite membership was chosen from measured expert success (``benchmarks/envs.py
profiles``): every task of ``goal``, ``object`` and ``tiny`` has a clean-expert success rate of
1.0 on the collection seeds; ``long`` keeps multi-stage tasks (grasp, carry, place or insert).

This module imports no simulator, so the CLI and the registry load fast.
"""

from __future__ import annotations

from dataclasses import dataclass

#: A natural-language instruction for each of the 50 Meta-World v3 tasks. Within a suite they
#: are distinct, so a language-conditioned policy can tell tasks sharing a scene apart
#: (faucet-open / faucet-close, door-lock / door-unlock, ...).
INSTRUCTIONS: dict[str, str] = {
    "assembly-v3": "pick up the nut by its handle and slide it down onto the peg",
    "basketball-v3": "pick up the ball and dunk it into the basketball hoop",
    "bin-picking-v3": "pick the puck out of the red bin and drop it into the blue bin",
    "box-close-v3": "pick up the lid and put it on the box to close it",
    "button-press-topdown-v3": "press the button down from above",
    "button-press-topdown-wall-v3": "reach over the wall and press the button down from above",
    "button-press-v3": "push the button in from the front",
    "button-press-wall-v3": "reach around the wall and push the button in from the front",
    "coffee-button-v3": "press the button on the coffee machine",
    "coffee-pull-v3": "pull the mug away from the coffee machine",
    "coffee-push-v3": "push the mug under the spout of the coffee machine",
    "dial-turn-v3": "turn the dial half a turn",
    "disassemble-v3": "lift the nut by its handle off the peg",
    "door-close-v3": "swing the door shut",
    "door-lock-v3": "turn the door lock down to lock the door",
    "door-open-v3": "pull the door open by its handle",
    "door-unlock-v3": "turn the door lock up to unlock the door",
    "drawer-close-v3": "push the drawer closed",
    "drawer-open-v3": "pull the drawer open by its handle",
    "faucet-close-v3": "turn the faucet handle clockwise to close it",
    "faucet-open-v3": "turn the faucet handle counter-clockwise to open it",
    "hammer-v3": "pick up the hammer and drive the nail into the wall",
    "hand-insert-v3": "move the gripper into the hole in the table",
    "handle-press-side-v3": "press the handle on the side down",
    "handle-press-v3": "press the handle down",
    "handle-pull-side-v3": "pull the handle on the side up",
    "handle-pull-v3": "pull the handle up",
    "lever-pull-v3": "pull the lever up",
    "peg-insert-side-v3": "pick up the peg and insert it sideways into the hole",
    "peg-unplug-side-v3": "pull the peg sideways out of the hole",
    "pick-out-of-hole-v3": "lift the puck out of the hole in the table",
    "pick-place-v3": "pick up the puck and place it at the goal",
    "pick-place-wall-v3": "pick up the puck, lift it over the wall and place it at the goal",
    "plate-slide-back-side-v3": "slide the plate sideways out of the cabinet",
    "plate-slide-back-v3": "slide the plate back out of the cabinet",
    "plate-slide-side-v3": "slide the plate sideways into the cabinet",
    "plate-slide-v3": "slide the plate forward into the cabinet",
    "push-back-v3": "push the puck backwards to the goal",
    "push-v3": "push the puck to the goal",
    "push-wall-v3": "push the puck around the wall to the goal",
    "reach-v3": "move the gripper to the goal position",
    "reach-wall-v3": "move the gripper over the wall to the goal position",
    "shelf-place-v3": "pick up the puck and put it on the shelf",
    "soccer-v3": "kick the ball into the goal",
    "stick-pull-v3": "grab the stick and use it to pull the handle of the box",
    "stick-push-v3": "grab the stick and use it to push the box",
    "sweep-into-v3": "sweep the puck into the hole",
    "sweep-v3": "sweep the puck off the edge of the table",
    "window-close-v3": "slide the window closed",
    "window-open-v3": "slide the window open",
}

#: Mean length in steps of the clean scripted expert's successful episodes per task, measured on
#: the 20 collection seeds of base seed 0 (``benchmarks/envs.py lengths`` regenerates it).
CLEAN_EXPERT_MEAN_LENGTH: dict[str, float] = {
    "assembly-v3": 89.3,
    "basketball-v3": 111.2,
    "bin-picking-v3": 119.0,
    "box-close-v3": 104.7,
    "button-press-topdown-v3": 68.1,
    "button-press-topdown-wall-v3": 58.9,
    "button-press-v3": 60.3,
    "button-press-wall-v3": 64.7,
    "coffee-button-v3": 36.9,
    "coffee-pull-v3": 78.9,
    "coffee-push-v3": 53.5,
    "dial-turn-v3": 74.0,
    "disassemble-v3": 137.9,
    "door-close-v3": 66.5,
    "door-lock-v3": 82.2,
    "door-open-v3": 79.3,
    "door-unlock-v3": 45.8,
    "drawer-close-v3": 78.4,
    "drawer-open-v3": 88.8,
    "faucet-close-v3": 65.9,
    "faucet-open-v3": 59.8,
    "hammer-v3": 65.8,
    "hand-insert-v3": 58.7,
    "handle-press-side-v3": 45.4,
    "handle-press-v3": 31.6,
    "handle-pull-side-v3": 83.0,
    "handle-pull-v3": 101.2,
    "lever-pull-v3": 78.5,
    "peg-insert-side-v3": 110.6,
    "peg-unplug-side-v3": 112.7,
    "pick-out-of-hole-v3": 115.3,
    "pick-place-v3": 52.1,
    "pick-place-wall-v3": 87.8,
    "plate-slide-back-side-v3": 47.2,
    "plate-slide-back-v3": 55.8,
    "plate-slide-side-v3": 47.3,
    "plate-slide-v3": 50.6,
    "push-back-v3": 161.7,
    "push-v3": 61.2,
    "push-wall-v3": 81.7,
    "reach-v3": 44.8,
    "reach-wall-v3": 44.0,
    "shelf-place-v3": 87.8,
    "soccer-v3": 73.6,
    "stick-pull-v3": 116.1,
    "stick-push-v3": 72.0,
    "sweep-into-v3": 53.2,
    "sweep-v3": 90.2,
    "window-close-v3": 82.0,
    "window-open-v3": 89.5,
}


#: A stable number per task (its rank among the 50 names, sorted), keying the random streams of
#: an episode, so that a task's episodes are the same whichever suite or subset they run in.
TASK_IDS: dict[str, int] = {task: i for i, task in enumerate(sorted(INSTRUCTIONS))}


def _step_limit(clean_mean_length: float) -> int:
    """Three times the clean expert's mean length, rounded up to a multiple of 10, in [150, 500]."""
    return int(min(500, max(150, -(-3 * clean_mean_length // 10) * 10)))


#: Episode step limit per task (Meta-World's own limit is 500 for every task), by
#: :func:`_step_limit`: a perturbed expert or a learned policy gets ample time, a stuck one does
#: not spend 500 steps of rendering.
MAX_STEPS: dict[str, int] = {task: _step_limit(n) for task, n in CLEAN_EXPERT_MEAN_LENGTH.items()}


@dataclass(frozen=True)
class Suite:
    """A named set of Meta-World v3 tasks evaluated and collected together."""

    name: str
    """Registry key, e.g. ``long``."""
    tasks: tuple[str, ...]
    """Meta-World v3 task names, e.g. ``("reach-v3", "push-v3")``; their order is the task index."""
    description: str
    """One line: what the suite exercises."""
    letter: str | None = None
    """One-letter code of continual-learning stage strings (``L30 -> L15+G15``), or None."""
    long_horizon: bool = False
    """True for the long-horizon suite of the few-shot protocol."""

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError(f"suite {self.name!r} has no tasks")
        check_tasks(self.tasks)
        if len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"suite {self.name!r} lists a task twice: {self.tasks}")
        instructions = [INSTRUCTIONS[t] for t in self.tasks]
        if len(set(instructions)) != len(instructions):
            raise ValueError(f"suite {self.name!r} has two tasks with one instruction")
        if self.letter is not None and (len(self.letter) != 1 or not self.letter.isupper()):
            raise ValueError(f"suite letter must be one upper-case letter, got {self.letter!r}")


def check_tasks(tasks: tuple[str, ...] | list[str]) -> None:
    """Raise a ValueError naming any task that is not a Meta-World v3 task."""
    unknown = [t for t in tasks if t not in INSTRUCTIONS]
    if unknown:
        raise ValueError(
            f"unknown Meta-World task(s) {unknown}; task names end in -v3, e.g. 'reach-v3'. "
            f"Known tasks: {', '.join(sorted(INSTRUCTIONS))}"
        )


SUITES: dict[str, Suite] = {
    suite.name: suite
    for suite in (
        Suite(
            name="long",
            tasks=(
                "assembly-v3",
                "bin-picking-v3",
                "box-close-v3",
                "disassemble-v3",
                "pick-out-of-hole-v3",
                "pick-place-wall-v3",
                "peg-insert-side-v3",
                "shelf-place-v3",
            ),
            description="long-horizon, multi-stage: grasp, carry, then place or insert (few-shot)",
            letter="L",
            long_horizon=True,
        ),
        Suite(
            name="goal",
            tasks=(
                "door-lock-v3",
                "door-unlock-v3",
                "faucet-open-v3",
                "faucet-close-v3",
                "handle-press-v3",
                "handle-pull-v3",
                "plate-slide-v3",
                "plate-slide-back-v3",
            ),
            description="pairs of tasks in one scene that only the instruction tells apart",
            letter="G",
        ),
        Suite(
            name="object",
            tasks=(
                "coffee-push-v3",
                "coffee-pull-v3",
                "hammer-v3",
                "stick-push-v3",
                "sweep-v3",
                "push-wall-v3",
                "dial-turn-v3",
                "lever-pull-v3",
            ),
            description="a different object or tool per task: push, pull, turn, hammer, sweep",
            letter="O",
        ),
        Suite(
            name="mt10",
            tasks=(
                "reach-v3",
                "push-v3",
                "pick-place-v3",
                "door-open-v3",
                "drawer-open-v3",
                "drawer-close-v3",
                "button-press-topdown-v3",
                "peg-insert-side-v3",
                "window-open-v3",
                "window-close-v3",
            ),
            description="Meta-World's standard MT10 set",
        ),
        Suite(
            name="tiny",
            tasks=("reach-v3", "coffee-button-v3"),
            description="two short, easy tasks for tests and smoke runs",
        ),
    )
}


def get_suite(name: str) -> Suite:
    """The suite registered as ``name``; a ValueError listing the suites otherwise."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; choose one of: {', '.join(SUITES)}")
    return SUITES[name]


def suite_by_letter(letter: str) -> Suite:
    """The suite with continual-learning code ``letter`` (L, G or O)."""
    for suite in SUITES.values():
        if suite.letter == letter:
            return suite
    codes = ", ".join(f"{s.letter}={s.name}" for s in SUITES.values() if s.letter)
    raise ValueError(f"no suite has the letter {letter!r}; the codes are {codes}")


def resolve_tasks(suite: str, tasks: tuple[str, ...] | None = None) -> tuple[str, ...]:
    """The tasks of ``suite``, or the given subset of them (in the order given)."""
    members = get_suite(suite).tasks
    if tasks is None:
        return members
    if not tasks:
        raise ValueError("the task list is empty; leave it out to use the whole suite")
    check_tasks(tasks)
    outside = [t for t in tasks if t not in members]
    if outside:
        raise ValueError(
            f"task(s) {outside} are not in suite {suite!r}, whose tasks are {', '.join(members)}"
        )
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"a task is listed twice: {tasks}")
    return tuple(tasks)


def task_from_instruction(instruction: str) -> str:
    """The task whose instruction is ``instruction`` (instructions are unique across tasks)."""
    if instruction not in _TASK_OF_INSTRUCTION:
        raise ValueError(f"no Meta-World task has the instruction {instruction!r}")
    return _TASK_OF_INSTRUCTION[instruction]


def max_steps(task: str) -> int:
    """The episode step limit of ``task`` (see :data:`MAX_STEPS`)."""
    check_tasks([task])
    return MAX_STEPS[task]


_TASK_OF_INSTRUCTION = {text: task for task, text in INSTRUCTIONS.items()}
if len(_TASK_OF_INSTRUCTION) != len(INSTRUCTIONS):
    raise RuntimeError("two Meta-World tasks share one instruction")
