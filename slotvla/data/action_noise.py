"""Noise injected into the expert's executed actions while its clean actions are recorded (DART).

A policy cloned from clean demos only ever saw the expert's own states, so a small error in closed loop
leaves it where no label taught it what to do: in the main-table evaluation the L-Object ORC stopped
lifting 4 cm below the expert's carry height and drove the held object into the basket's rim, or shut
the gripper early in the air and, seeing closed fingers, kept it shut. Recording with noise (Laskey et
al., 2017, "DART") puts the demo in such states, and the expert, which acts from the simulator state,
labels the way back. The file keeps the clean action as `actions` (the label) and what ran as
`executed_actions`; the states are those the executed actions reached.

Two kinds, both off by default:
- motion: AR(1) Gaussian noise added to the six motion entries (position, then rotation at half the
  scale), correlated over about `1 / (1 - rho)` steps so that it drifts the arm instead of averaging out;
- gripper: while the expert holds the gripper open, with `gripper_rate` per step the fingers are
  commanded shut for 3..`gripper_max_steps` steps, then open again (never the other way round: an
  opened gripper drops what it holds, and the try fails instead of teaching a recovery).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from slotvla.libero.motion import CLOSE


@dataclass(frozen=True)
class ActionNoise:
    """How much noise a recording injects; `ActionNoise()` is none."""

    sigma: float = 0.0  # std of the position entries' noise, in action units ([-1, 1] full scale)
    rho: float = 0.9  # AR(1) correlation from one step to the next
    gripper_rate: float = 0.0  # per open step, the probability that a wrong close starts
    gripper_max_steps: int = 10  # a wrong close lasts 3..this many steps

    def __post_init__(self) -> None:
        if not 0.0 <= self.sigma <= 1.0:
            raise ValueError(f"action noise sigma is {self.sigma}, expected 0..1 (action units)")
        if not 0.0 <= self.rho < 1.0:
            raise ValueError(f"action noise rho is {self.rho}, expected 0 <= rho < 1")
        if not 0.0 <= self.gripper_rate <= 1.0:
            raise ValueError(f"gripper noise rate is {self.gripper_rate}, expected a probability in [0, 1]")
        if self.gripper_max_steps < 3:
            raise ValueError(f"gripper noise max steps is {self.gripper_max_steps}, expected >= 3")

    @property
    def active(self) -> bool:
        return self.sigma > 0 or self.gripper_rate > 0

    def as_dict(self) -> dict:
        return asdict(self)


class NoisyExecution:
    """The executed action of each step of one episode, drawn from `rng` (seed it per episode)."""

    def __init__(self, noise: ActionNoise, rng: np.random.Generator):
        self.noise, self.rng = noise, rng
        self._motion = np.zeros(6)  # (6,) the AR(1) state, unit variance
        self._scale = np.r_[np.ones(3), np.full(3, 0.5)] * noise.sigma  # rotation at half the scale
        self._shut_left = 0  # steps left of a wrong close

    def __call__(self, clean: np.ndarray) -> np.ndarray:
        """(7,) clean action -> (7,) executed action, motion clipped to the action range."""
        n = self.noise
        out = np.array(clean, dtype=np.float64)
        if n.sigma > 0:
            step = self.rng.standard_normal(6)
            self._motion = n.rho * self._motion + np.sqrt(1.0 - n.rho**2) * step
            out[:6] = np.clip(out[:6] + self._scale * self._motion, -1.0, 1.0)
        if n.gripper_rate > 0:
            opening = out[6] < 0  # the expert commands open (-1)
            if not opening:
                self._shut_left = 0
            elif self._shut_left == 0 and self.rng.random() < n.gripper_rate:
                self._shut_left = int(self.rng.integers(3, n.gripper_max_steps + 1))
            if self._shut_left > 0:
                out[6] = CLOSE
                self._shut_left -= 1
        return out
