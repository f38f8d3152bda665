"""The fixed tendons that stand for a URDF's mimic joints, built with the stiffness and damping a body asks for.

SAPIEN (and ManiSkill's builder after it) models each mimic joint of a URDF as a PhysX fixed tendon between the
driving and the driven joint, stiffness 1e5 and no damping, and offers no way to change a tendon once built. On
the Inspire hand's finger links (3-8 g) that undamped spring makes the coupled joints chatter at PhysX's joint
speed limit, and a finger pressed into the object then takes the whole articulation to NaN within a few steps
(ManiSkill issue #925; `benchmarks/hand_divergence.py`: 0 of 48 scripted grasps diverge, but 12 of 48 pushed 4 cm
into the toy; with tendons as stiff and as damped as the hand's own finger drives, 0 of 240, and as many lifts
or more). `tendons_built_as` sets the two numbers for the tendons built inside it.
"""

from __future__ import annotations

from contextlib import contextmanager

from lego_min.rendering import configure_vulkan

configure_vulkan()

import sapien  # noqa: E402


@contextmanager
def tendons_built_as(stiffness: float, damping: float):
    """Inside this block every fixed tendon built (the agent's mimic joints) gets `stiffness` and `damping`;
    stiffness 0 builds none, so the coupled joints swing free. The builder's own method is back afterwards."""
    if stiffness < 0 or damping < 0:
        raise ValueError(f"a tendon's stiffness and damping must be >= 0, got {stiffness} and {damping}")
    articulation = sapien.physx.PhysxArticulation
    create = articulation.create_fixed_tendon

    def create_tuned(self, *args, **kwargs):
        if stiffness == 0:
            return None
        return create(self, *args, **{**kwargs, "stiffness": stiffness, "damping": damping})

    articulation.create_fixed_tendon = create_tuned
    try:
        yield
    finally:
        articulation.create_fixed_tendon = create


__all__ = ["tendons_built_as"]
