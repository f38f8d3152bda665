"""lego-min: a laptop-scale rebuild of LEGO, "Learning to Grasp Anything by Playing with Random Toys" (ICLR 2026).

Sub-packages, in the order the course meets them:
    lego_min.toys    -- Cézanne toys: primitives, sampling, meshes (chapter 1)
    lego_min.sim     -- ManiSkill scenes, grasp planning, demonstrations (chapter 2)
    lego_min.vision  -- ViT, detection pooling, MAE pretraining, feature cache (chapter 3)
    lego_min.policy  -- the transformer policy, training and closed-loop evaluation (chapters 4-5)
    lego_min.course  -- the exercise/grading machinery behind the chapters
"""

__version__ = "0.1.0"
