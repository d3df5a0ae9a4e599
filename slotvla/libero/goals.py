"""Turn a LIBERO task's BDDL goal into the plan the scripted expert follows (numpy only).

LIBERO parses the BDDL file into `env.parsed_problem["goal_state"]`, a list of predicates such as
`["on", "akita_black_bowl_1", "plate_1"]`, `["in", "alphabet_soup_1", "basket_1_contain_region"]`,
`["open", "wooden_cabinet_1_middle_region"]`, `["turnon", "flat_stove_1"]` or `["close", "microwave_1"]`.
A goal is a conjunction; its plan does the predicates in the BDDL's order, except that every `close` comes
last (libero_10 writes "close the drawer" before "put the bowl in it").
"""

from __future__ import annotations

from dataclasses import dataclass


class UnsupportedTask(ValueError):
    """The scripted expert has no plan for this task's goal."""


@dataclass(frozen=True)
class PickPlace:
    """Pick `obj` up and put it on or into `target` (an object, a fixture, or a region site)."""

    obj: str
    target: str
    relation: str  # "on" | "in"


@dataclass(frozen=True)
class OpenDrawer:
    """Pull the drawer whose region site is `region` open (e.g. `wooden_cabinet_1_middle_region`)."""

    region: str


@dataclass(frozen=True)
class TurnOn:
    """Turn a stove's knob to on."""

    fixture: str


@dataclass(frozen=True)
class Close:
    """Push a drawer (its region site, e.g. `white_cabinet_1_bottom_region`) or a hinged door (the fixture,
    e.g. `microwave_1`) shut."""

    target: str


Step = PickPlace | OpenDrawer | TurnOn | Close


def step_predicate(step: Step) -> list[str]:
    """The BDDL predicate a step makes true (LIBERO's `_eval_predicate` checks it)."""
    if isinstance(step, PickPlace):
        return [step.relation, step.obj, step.target]
    if isinstance(step, OpenDrawer):
        return ["open", step.region]
    if isinstance(step, TurnOn):
        return ["turnon", step.fixture]
    return ["close", step.target]


def plan_from_goal(goal_state: list[list[str]]) -> list[Step]:
    """The steps that reach a goal, in order; raises UnsupportedTask for predicates it cannot reach."""
    steps: list[Step] = []
    for pred in goal_state:
        head = pred[0].lower()
        if head in ("on", "in") and len(pred) == 3:
            steps.append(PickPlace(pred[1], pred[2], head))
        elif head == "open" and len(pred) == 2:
            steps.append(OpenDrawer(pred[1]))
        elif head == "turnon" and len(pred) == 2:
            steps.append(TurnOn(pred[1]))
        elif head == "close" and len(pred) == 2:
            steps.append(Close(pred[1]))
        else:
            raise UnsupportedTask(f"goal predicate {pred!r}: the scripted expert handles on, in, open, turnon, close")
    return [s for s in steps if not isinstance(s, Close)] + [s for s in steps if isinstance(s, Close)]
