"""Ladder rungs beyond the course's recipe, kept runnable with their results (chapter 5's ladder).

None of them is part of the course's recipe (the first three were rejected; DAgger is being measured, issue 20);
each module's docstring says what it tried and what it gave.

    tcp_actions.py  the policy predicts hand poses, inverse kinematics gives the joint targets ("tcp")
    anchor.py       hand poses relative to the object's position read from the first frame by a probe
                    ("tcp-anchored"), or its true position ("tcp-anchored-true", the oracle's check of the frame).
                    The anchor that panned out, the masks' triangulated centroid, is the course's action frame:
                    lego_min.policy.anchored_actions ("tcp-anchored-mask", issue 39)
    ensemble.py     several policies' chunks averaged (`lego-min ensemble`)
    dagger.py       DAgger with the planner as the expert: label the states the policy reaches (benchmarks/dagger.py)

Importing this package registers their action codecs with lego_min.policy.actions, so
`TrainConfig(action_mode="tcp")` works after `import lego_min.experiments`, and a checkpoint trained with
one loads anywhere (it records the module of its codec). Their results: results/ladder/ (README there).
"""

from lego_min.experiments import anchor, tcp_actions  # noqa: F401  (register their codecs)
