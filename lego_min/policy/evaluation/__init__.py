"""Closed-loop zero-shot evaluation of a LEGO policy (the paper's simulation protocol, appendix "Evaluation").

Each object is placed at the 16 points of a 4x4 grid (x, y in {-0.075, -0.025, 0.025, 0.075} m around the
workspace centre), its yaw drawn from a seed. At every control step the two policy cameras are rendered, the
ground-truth target mask is taken, the frozen encoder pools the object features and the policy (through
`PolicyRunner`) sees the step. Every `execute_steps` steps the policy's newest K-step chunk replaces the
plan, which is then run open loop. A trial succeeds when the object is held above the success height
before `max_steps` control steps.

One job per file:
    protocol.py   EvalConfig and the protocol's small pieces (seeds, grid order, chunk schedule, gripper)
    objects.py    what an object name means: ycb16, the validation toys, the training toys, single ids
    rollout.py    one closed-loop episode and its grasp diagnostics
    run.py        many episodes: worker processes, the resume fingerprint, `evaluate`
    artefacts.py  what an evaluation leaves: eval_info.json, the markdown table, videos, highlights
    cli.py        `lego-min eval`
"""

from lego_min.policy.evaluation.artefacts import (
    FILMSTRIP_FILE,
    HIGHLIGHTS_FILE,
    INFO_FILE,
    TABLE_FILE,
    build_info,
    markdown_table,
    write_highlights,
)
from lego_min.policy.evaluation.objects import everyday_ids, object_spec, resolve_objects, training_toys
from lego_min.policy.evaluation.protocol import (
    GRID_ORDER,
    GRID_SIZE,
    VALIDATION_EVERYDAY,
    VALIDATION_OBJECTS,
    EvalConfig,
    chunk_schedule,
    episode_plan,
    executed_action,
    stable_seed,
)
from lego_min.policy.evaluation.rollout import GraspTrace, run_episode
from lego_min.policy.evaluation.run import CONFIG_FILE, EPISODES_FILE, default_out, evaluate, fingerprint

__all__ = [
    "CONFIG_FILE",
    "EPISODES_FILE",
    "FILMSTRIP_FILE",
    "GRID_ORDER",
    "GRID_SIZE",
    "HIGHLIGHTS_FILE",
    "INFO_FILE",
    "TABLE_FILE",
    "VALIDATION_EVERYDAY",
    "VALIDATION_OBJECTS",
    "EvalConfig",
    "GraspTrace",
    "build_info",
    "chunk_schedule",
    "default_out",
    "episode_plan",
    "everyday_ids",
    "evaluate",
    "executed_action",
    "fingerprint",
    "markdown_table",
    "object_spec",
    "resolve_objects",
    "run_episode",
    "stable_seed",
    "training_toys",
    "write_highlights",
]
