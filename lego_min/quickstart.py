"""`lego-min quickstart`: the shipped course policy grasping ycb16 objects it never saw, in a few minutes.

The repository ships one trained policy, `checkpoints/course-detpool` (`lego-min package` of the course
profile's DetPool policy: the policy, its frozen encoder in float16, their eval_info), so that a fresh clone
sees the whole method work before it trains anything. This evaluates it on a few ycb16 objects at a few
grid placements each, every trial recorded: the success table, one MP4 per trial (`videos/*_success.mp4` for
the grasps that held) and `highlights.mp4`, under `<LEGO_DATA>/quickstart/shipped`. `make quickstart` runs
it first, then the pipeline at quick scale.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lego_min.paths import SHIPPED_POLICY, data_dir
# Four ycb16 objects of different shapes that the course DetPool policy grasped most often (6, 6, 6 and 5 of 16)
OBJECTS = ("002_master_chef_can", "005_tomato_soup_can", "061_foam_brick", "012_strawberry")
EPISODES_PER_OBJECT = 4  # the first grid placements: a transversal, each in another row and column
MAX_STEPS = 160  # the course profile's time limit


@dataclass
class QuickstartConfig:
    """`lego-min quickstart`: evaluate the shipped policy on a few ycb16 objects, every trial filmed."""

    checkpoint: Path = SHIPPED_POLICY
    """the policy to show (the shipped course policy by default)"""
    objects: tuple[str, ...] = OBJECTS
    """ycb16 object ids"""
    episodes_per_object: int = EPISODES_PER_OBJECT
    workers: int = 2
    out: Path | None = None
    """default <LEGO_DATA>/quickstart/shipped"""


def run_quickstart(config: QuickstartConfig) -> dict:
    """Evaluate and return the eval_info dict (resumes like `lego-min eval`)."""
    from lego_min.errors import UserError
    from lego_min.policy.evaluation import EvalConfig, evaluate

    if not (Path(config.checkpoint) / "config.json").exists():
        raise UserError(f"no policy at {config.checkpoint}: a clone of the repository ships checkpoints/course-detpool; "
                        "pass --checkpoint to show another one")
    out = Path(config.out) if config.out else data_dir() / "quickstart" / "shipped"
    return evaluate(EvalConfig(checkpoint=Path(config.checkpoint), objects=tuple(config.objects),
                               episodes_per_object=config.episodes_per_object, max_steps=MAX_STEPS, workers=config.workers,
                               record_per_object=config.episodes_per_object, out=out))


def run(argv: list[str], prog: str) -> int:
    import tyro

    from lego_min.policy.evaluation.artefacts import markdown_table
    from lego_min.rendering import configure_vulkan

    configure_vulkan()
    config = tyro.cli(QuickstartConfig, args=argv, prog=prog)
    info = run_quickstart(config)
    out = Path(config.out) if config.out else data_dir() / "quickstart" / "shipped"
    print(markdown_table(info))
    grasps = sorted((out / "videos").glob("*_success.mp4"))
    print(f"{len(grasps)} grasp(s) filmed: {grasps[0] if grasps else 'none this time'}; all trials in {out / 'videos'}")
    return 0
