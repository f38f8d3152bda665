"""The paper's published numbers, in one place: the pipeline's report, chapter 5 and chapter 7 read them here.

Source: *Learning to Grasp Anything by Playing with Random Toys* (LEGO, ICLR 2026), the tables named below.
"""

# Table "Results of zero-shot grasping in simulation" (ManiSkill, YCB): success % by number of toy demos.
PAPER_DEMOS = (250, 500, 1000, 1500, 2000, 2500)
PAPER_SIM_TABLE = {
    "attn": (34.71, 40.10, 44.23, 48.27, 49.81, 51.63),
    "cls": (24.71, 20.29, 36.92, 41.44, 42.40, 49.81),
    "mean": (32.98, 30.38, 36.15, 39.90, 40.29, 40.58),
    "detpool": (56.63, 68.17, 71.15, 74.62, 76.83, 80.00),
}
POOLING_NAMES = {"oracle": "Oracle (true object state)", "detpool": "Det Pooling", "attn": "Attn Pooling",
                 "cls": "CLS Pooling", "mean": "Mean Pooling"}

# Table "Zero-shot grasping results on the real Franka robot" (DROID set-up, 64 YCB objects, 1,500 toy demos).
PAPER_REAL_FRANKA = {
    "ShapeGrasp (GPT-4o, not tuned on toys)": 26.56,
    "pi0-FAST (zero-shot)": 61.82,
    "OpenVLA-OFT (tuned on toys)": 9.47,
    "pi0-FAST (tuned on toys)": 76.56,
    "LEGO, Det Pooling (86M)": 66.67,
}
