"""Meta-World v3 task names, named task sets and the instruction text of every task.

WCD names a task as Meta-World does without the version suffix ("pick-place", not
"pick-place-v3"); `canonical_task` accepts either spelling.
"""

from __future__ import annotations

# Meta-World's MT10 benchmark, in its order
MT10: tuple[str, ...] = (
    "reach",
    "push",
    "pick-place",
    "door-open",
    "drawer-open",
    "drawer-close",
    "button-press-topdown",
    "peg-insert-side",
    "window-open",
    "window-close",
)

# one instruction per task: what a person would tell the robot
INSTRUCTIONS: dict[str, str] = {
    "assembly": "Pick up the nut and place it over the peg.",
    "basketball": "Pick up the ball and drop it into the basket.",
    "bin-picking": "Move the cube from one bin to the other.",
    "box-close": "Pick up the lid and put it on the box.",
    "button-press-topdown": "Press the button down from above.",
    "button-press-topdown-wall": "Reach over the wall and press the button down from above.",
    "button-press": "Press the button from the front.",
    "button-press-wall": "Reach around the wall and press the button from the front.",
    "coffee-button": "Press the button on the coffee machine.",
    "coffee-pull": "Pull the mug away from the coffee machine.",
    "coffee-push": "Push the mug under the coffee machine.",
    "dial-turn": "Turn the dial.",
    "disassemble": "Lift the nut off the peg.",
    "door-close": "Close the door.",
    "door-lock": "Turn the door lock to locked.",
    "door-open": "Open the door by its handle.",
    "door-unlock": "Turn the door lock to unlocked.",
    "hand-insert": "Move the hand into the hole in the table.",
    "drawer-close": "Push the drawer closed.",
    "drawer-open": "Pull the drawer open.",
    "faucet-open": "Turn the faucet handle to open it.",
    "faucet-close": "Turn the faucet handle to close it.",
    "hammer": "Pick up the hammer and drive the nail in.",
    "handle-press-side": "Press the handle down from the side.",
    "handle-press": "Press the handle down.",
    "handle-pull-side": "Pull the handle up from the side.",
    "handle-pull": "Pull the handle up.",
    "lever-pull": "Pull the lever up.",
    "peg-insert-side": "Pick up the peg and insert it into the hole from the side.",
    "pick-place-wall": "Pick up the puck, lift it over the wall and place it at the goal.",
    "pick-out-of-hole": "Pick the peg out of the hole and lift it to the goal.",
    "reach": "Move the hand to the goal.",
    "push-back": "Push the puck backwards to the goal.",
    "push": "Push the puck to the goal.",
    "pick-place": "Pick up the puck and place it at the goal.",
    "plate-slide": "Slide the plate into the cabinet.",
    "plate-slide-side": "Slide the plate sideways into the cabinet.",
    "plate-slide-back": "Slide the plate back out of the cabinet.",
    "plate-slide-back-side": "Slide the plate sideways out of the cabinet.",
    "peg-unplug-side": "Pull the peg out of the socket sideways.",
    "soccer": "Push the ball into the goal.",
    "stick-push": "Grasp the stick and push the box with it.",
    "stick-pull": "Grasp the stick and pull the box with it.",
    "push-wall": "Push the puck around the wall to the goal.",
    "reach-wall": "Move the hand over the wall to the goal.",
    "shelf-place": "Pick up the puck and place it on the shelf.",
    "sweep-into": "Sweep the puck into the hole.",
    "sweep": "Sweep the puck off the table.",
    "window-open": "Slide the window open.",
    "window-close": "Slide the window closed.",
}

# all 50 tasks, in Meta-World's alphabetical environment order
MT50: tuple[str, ...] = tuple(sorted(INSTRUCTIONS))

# tasks whose goal is only a site (a point in space, not a visible object): their goal is drawn
# as a marker, since a pixel policy cannot see the default 1-2 pixel site at 64x64
GOAL_MARKER_TASKS: frozenset[str] = frozenset(
    {
        "reach",
        "reach-wall",
        "push",
        "push-wall",
        "push-back",
        "pick-place",
        "pick-place-wall",
        "pick-out-of-hole",
        "hand-insert",
        "stick-push",
        "stick-pull",
    }
)

# MT50's four difficulty groups as LeRobot's Meta-World evaluation reports them (easy 28,
# medium 11, hard 6, very hard 5 tasks), so that rates compare with its per-group rows
DIFFICULTY_GROUPS: dict[str, tuple[str, ...]] = {
    "easy": (
        "button-press",
        "button-press-topdown",
        "button-press-topdown-wall",
        "button-press-wall",
        "coffee-button",
        "dial-turn",
        "door-close",
        "door-lock",
        "door-open",
        "door-unlock",
        "drawer-close",
        "drawer-open",
        "faucet-close",
        "faucet-open",
        "handle-press",
        "handle-press-side",
        "handle-pull",
        "handle-pull-side",
        "lever-pull",
        "plate-slide",
        "plate-slide-back",
        "plate-slide-back-side",
        "plate-slide-side",
        "reach",
        "reach-wall",
        "window-close",
        "window-open",
        "peg-unplug-side",
    ),
    "medium": (
        "basketball",
        "bin-picking",
        "box-close",
        "coffee-pull",
        "coffee-push",
        "hammer",
        "peg-insert-side",
        "push-wall",
        "soccer",
        "sweep",
        "sweep-into",
    ),
    "hard": ("assembly", "hand-insert", "pick-out-of-hole", "pick-place", "push", "push-back"),
    "very-hard": ("shelf-place", "disassemble", "stick-pull", "stick-push", "pick-place-wall"),
}

TASK_SETS: dict[str, tuple[str, ...]] = {
    "mt10": MT10,
    "mt50": MT50,
    # "mt50-easy" ... "mt50-very-hard": the difficulty groups (plain "easy" and "hard" are scenes)
    **{f"mt50-{group}": tasks for group, tasks in DIFFICULTY_GROUPS.items()},
}


class UnknownTaskError(ValueError):
    """A task or task-set name that is not one of Meta-World's."""


def canonical_task(name: str) -> str:
    """``"pick-place-v3"`` or ``"pick-place"`` -> ``"pick-place"``; unknown names raise."""
    short = name.strip().lower().removesuffix("-v3")
    if short not in INSTRUCTIONS:
        close = [t for t in MT50 if short and (short in t or t in short)]
        hint = f" (did you mean {', '.join(close[:4])}?)" if close else ""
        raise UnknownTaskError(
            f"unknown Meta-World task {name!r}{hint}; task sets: {', '.join(TASK_SETS)}"
        )
    return short


def resolve_tasks(spec: str) -> tuple[str, ...]:
    """A task-set name (``mt10``, ``mt50``) or comma-separated task names -> task names."""
    out: list[str] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        names = TASK_SETS.get(part.lower()) or (canonical_task(part),)
        out.extend(n for n in names if n not in out)
    if not out:
        raise UnknownTaskError(f"no tasks in {spec!r}")
    return tuple(out)


def difficulty(task: str) -> str:
    """The MT50 difficulty group of `task`: ``easy``, ``medium``, ``hard`` or ``very-hard``."""
    name = canonical_task(task)
    return next(group for group, tasks in DIFFICULTY_GROUPS.items() if name in tasks)


def instruction(task: str) -> str:
    """The instruction text of `task`."""
    return INSTRUCTIONS[canonical_task(task)]


def metaworld_name(task: str) -> str:
    """WCD's task name -> Meta-World's environment name (``reach`` -> ``reach-v3``)."""
    return canonical_task(task) + "-v3"
