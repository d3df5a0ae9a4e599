"""The LIBERO evaluation protocol as OpenVLA and openpi run it (DESIGN.md, Evaluation protocol)."""

from __future__ import annotations

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")

# Policy steps allowed after the settle steps; the longest demonstration of each suite plus a margin.
MAX_POLICY_STEPS: dict[str, int] = {
    "libero_spatial": 220,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}

# Objects fall onto the table during the first steps after an initial state is loaded; these steps
# send a no-motion, gripper-open action and are not counted as policy steps.
SETTLE_STEPS = 10
DUMMY_ACTION = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)

# The paper reports 20 rollouts per task.
DEFAULT_TRIALS = 20

ACTION_DIM = 7
ACTION_MEANING = (
    "delta EEF position xyz, delta EEF axis-angle rotation xyz (OSC_POSE, each scaled to [-1, 1]), "
    "gripper (-1 open, +1 close)"
)


def check_suite(suite: str) -> str:
    """Return `suite` if it is a LIBERO suite this project evaluates, else raise a clear error."""
    if suite not in MAX_POLICY_STEPS:
        raise ValueError(f"unknown suite {suite!r}; expected one of {', '.join(SUITES)}")
    return suite
