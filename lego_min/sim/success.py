"""What counts as a successful grasp, in one place (the env evaluates it; evaluation reports its words).

The paper's rule is a held grasp: the object lifted above a height while the gripper holds it. A single
frame above the line, or an object knocked or flung upward, must not count, so the condition has to hold
for SUCCESS_HOLD_STEPS control steps in a row. This module imports no simulator.
"""

from __future__ import annotations

import torch

SUCCESS_HOLD_STEPS = 5  # consecutive control steps (0.25 s) lifted above the line and held by the gripper
SUCCESS_RULE = (
    "object's centre of mass above success_height (m, table top z = 0) while agent.is_grasping(object), "
    f"for {SUCCESS_HOLD_STEPS} consecutive control steps"
)


class HoldCounter:
    """Consecutive control steps a condition has held, advanced at most once per step number.

    evaluate() also runs outside env.step (inside reset, or when a demo script reads the object's height),
    so counting per call would let one step count twice.
    """

    def __init__(self):
        self.count: torch.Tensor | None = None
        self.step: int | None = None

    def update(self, step: int, condition: torch.Tensor) -> torch.Tensor:
        if self.count is None:
            self.count = torch.zeros_like(condition, dtype=torch.int32)
        if step != self.step:
            self.count = torch.where(condition, self.count + 1, torch.zeros_like(self.count))
            self.step = step
        return self.count
