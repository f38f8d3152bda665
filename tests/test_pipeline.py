"""The one-command pipeline at its smoke profile: every step runs, the report is written, a rerun skips."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from _smoke_run import run_smoke_pipeline, smoke_env
from lego_min import pipeline
from lego_min.errors import UserError


def test_profiles_name_the_requested_sizes():
    quick, course, paper = (pipeline.PROFILES[n] for n in ("quick", "course", "paper"))
    assert set(quick.poolings) == {"detpool", "mean"} and quick.n_demos <= 20
    assert course.n_toys == 250 and course.n_demos >= 500 and set(course.poolings) == set(pipeline.POOLINGS_ALL)
    assert course.eval_objects == ("ycb16",) and course.episodes_per_object == 16
    # choices are made on the validation toys: their demos give the validation L1, their trials the success
    assert course.val_demos_per_toy >= 1 and course.eval_val_toys
    # issue 39: the course adopts the labels and the action frame its rungs measured (results/labels/README.md);
    # the paper's profile keeps the paper's joint targets
    assert course.grasp_choice == "rule" and course.action_mode == "tcp-anchored-mask"
    assert paper.action_mode == "absolute"
    assert paper.n_demos == 2500 and paper.policy_preset == "vit-b" and paper.policy_batch == 512
    assert paper.vit_preset == "vit-l" and paper.policy_epochs == 900
    # 900 epochs of 2500 demos x ~150 frames at batch 512
    assert pipeline.policy_steps(paper, n_frames=375_000) == 659_180
    assert pipeline.policy_steps(quick, n_frames=10) == quick.policy_steps


def test_demo_choices_invalidate_the_demos_step_and_speed_settings_do_not():
    import dataclasses

    course = pipeline.PROFILES["course"]
    recorded = json.loads(json.dumps(dataclasses.asdict(course)))
    for change in (dict(reach_noise=0.05), dict(grasp_choice="diverse" if course.grasp_choice == "best" else "best"),
                   dict(grasp_choice="canonical"), dict(approach_cone_deg=5.0)):
        current = json.loads(json.dumps(dataclasses.asdict(dataclasses.replace(course, **change))))
        assert not pipeline._same_sizes(recorded, current, "demos"), change
    faster = json.loads(json.dumps(dataclasses.asdict(dataclasses.replace(course, collect_workers=8, threads=8))))
    assert all(pipeline._same_sizes(recorded, faster, step) for step in pipeline.STEPS)
    # a run recorded before the gripper option existed sent the raw command: its evaluation is out of date
    older = {k: v for k, v in recorded.items() if k != "binarize_gripper"}
    assert course.binarize_gripper and not pipeline._same_sizes(older, recorded, "eval")
    assert pipeline._same_sizes(older, recorded, "train")


def test_command_line_overrides_of_a_profile():
    course = pipeline.PROFILES["course"]
    more = pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", demos_per_toy=4, reach_noise=0.05))
    assert (more.demos_per_toy, more.min_demos, more.reach_noise) == (4, 1000, 0.05) and more.n_toys == 250
    assert pipeline.with_overrides(pipeline.PROFILES["quick"], pipeline.PipelineConfig(demos_per_toy=3)).min_demos == 0
    with pytest.raises(UserError, match="--demos-per-toy"):
        pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", demos_per_toy=0))
    wider = pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", n_toys=500, demos_per_toy=1))
    assert (wider.n_toys, wider.demos_per_toy, wider.min_demos) == (500, 1, 500)
    with pytest.raises(UserError, match="--n-toys"):
        pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", n_toys=0))
    top_down = pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", grasp_choice="canonical", approach_cone_deg=5))
    assert (top_down.grasp_choice, top_down.approach_cone_deg) == ("canonical", 5)
    with pytest.raises(UserError, match="--approach-cone-deg"):
        pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", approach_cone_deg=0))
    slow = pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", descent_steps=24, grasp_settle_steps=8))
    assert (slow.descent_steps, slow.grasp_settle_steps) == (24, 8)
    assert not pipeline._same_sizes(dataclasses.asdict(course), dataclasses.asdict(slow), "demos")
    older = {k: v for k, v in dataclasses.asdict(course).items() if k not in ("descent_steps", "grasp_settle_steps")}
    assert pipeline._same_sizes(older, dataclasses.asdict(course), "demos")  # a run from before the fields existed
    assert not pipeline._same_sizes(older, dataclasses.asdict(slow), "demos")
    with pytest.raises(UserError, match="--grasp-settle-steps"):
        pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", grasp_settle_steps=-1))
    # the paper's policy on the course's demos: joint targets instead of the adopted anchored hand poses
    joints = pipeline.with_overrides(course, pipeline.PipelineConfig(profile="course", action_mode="absolute"))
    assert (joints.grasp_choice, joints.action_mode, course.action_mode) == ("rule", "absolute", "tcp-anchored-mask")
    assert pipeline._same_sizes(dataclasses.asdict(course), dataclasses.asdict(joints), "pretrain")
    assert not pipeline._same_sizes(dataclasses.asdict(course), dataclasses.asdict(joints), "train")  # retrained
    older = {k: v for k, v in dataclasses.asdict(joints).items() if k != "action_mode"}
    assert pipeline._same_sizes(older, dataclasses.asdict(joints), "train")  # a run from before the field existed
    assert not pipeline._same_sizes(older, dataclasses.asdict(course), "train")


def test_the_profiles_default_approach_cone_is_the_grasp_samplers():
    from lego_min.sim.grasps import GraspConfig

    assert pipeline.Profile.approach_cone_deg == GraspConfig.approach_cone_deg


def test_a_root_holding_another_profiles_run_is_refused_before_anything_is_written(tmp_path):
    """Issue 10: `--profile quick --root <a smoke run>` used to overwrite profile.json and toys.json first."""
    smoke = json.dumps(dataclasses.asdict(pipeline.PROFILES["smoke"]))
    (tmp_path / "profile.json").write_text(smoke)
    (tmp_path / "toys").mkdir()
    (tmp_path / "toys" / "toys.json").write_text("[the smoke run's toys]")
    with pytest.raises(ValueError, match="holds a run of the 'smoke' profile"):
        pipeline.run_profile(pipeline.PROFILES["quick"], pipeline.PipelineConfig(profile="quick", root=tmp_path))
    assert (tmp_path / "profile.json").read_text() == smoke
    assert (tmp_path / "toys" / "toys.json").read_text() == "[the smoke run's toys]"
    assert not (tmp_path / "steps").exists()


def test_the_hand_body_has_its_own_runs_and_no_panda_options(tmp_path):
    """Issue 23 §3: `--embodiment inspire_left` collects the hand's demos in runs of their own."""
    hand = pipeline.PipelineConfig(profile="smoke", embodiment="inspire_left")
    profile = pipeline.with_overrides(pipeline.PROFILES["smoke"], hand)
    assert profile.embodiment == "inspire_left" and pipeline.PROFILES["smoke"].embodiment == "panda"
    assert pipeline.run_dir("course", "inspire_left").name == "course-inspire_left"
    assert pipeline.run_dir("course").name == "course"
    with pytest.raises(UserError, match="--grasp-choice, --approach-cone-deg shape the Panda's planned grasps"):
        pipeline.with_overrides(pipeline.PROFILES["smoke"], dataclasses.replace(hand, grasp_choice="best",
                                                                                 approach_cone_deg=5.0))
    with pytest.raises(UserError, match="oracle rung reads a Panda scene"):
        pipeline.with_overrides(pipeline.PROFILES["smoke"], dataclasses.replace(hand, poolings=("oracle", "detpool")))
    # a Panda run's folder is refused to the hand (and the other way) before anything is written
    panda = json.dumps(dataclasses.asdict(pipeline.PROFILES["smoke"]))
    (tmp_path / "profile.json").write_text(panda)
    with pytest.raises(UserError, match="holds a run with the panda body"):
        pipeline.run_profile(profile, dataclasses.replace(hand, root=tmp_path))
    assert (tmp_path / "profile.json").read_text() == panda and not (tmp_path / "steps").exists()


def test_a_collection_without_a_demo_stops_the_pipeline_saying_why(tmp_path):
    stats = {"totals": {"attempts": 12, "successes": 0, "failures": {"slipped": 9, "missed": 3}}}
    (tmp_path / "stats.json").write_text(json.dumps(stats))
    message = pipeline._no_demos_message(tmp_path, "inspire_left")
    assert "12 grasp attempts" in message and "3 missed, 9 slipped" in message and "results/hand" in message


@pytest.mark.sim
@pytest.mark.slow
def test_the_hand_smoke_pipeline_runs_end_to_end_and_its_policy_is_served(tmp_path_factory):
    """Issue 23: demos by the tilted pinch, pretraining, features, training, evaluation and the report with the
    Inspire hand (~1 min), then the trained policy served the hand's 12 numbers for the demos' own frames."""
    import subprocess
    import sys

    from lego_min.deploy import wire
    from lego_min.deploy.server import PolicySession
    from lego_min.paths import REPO_ROOT
    from lego_min.policy.runner import load_policy_runner
    from lego_min.sim.dataset import DemoDataset

    env = smoke_env(tmp_path_factory)
    root = Path(env["LEGO_DATA"]) / "runs" / "smoke-inspire_left"
    run = subprocess.run([sys.executable, "-m", "lego_min.cli", "pipeline", "--profile", "smoke", "--embodiment",
                          "inspire_left"], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    stats = json.loads((root / "demos" / "stats.json").read_text())["totals"]
    assert stats["successes"] >= 1  # the smoke toys: the first lifts at its first attempt
    eval_info = json.loads((root / "eval" / "detpool" / "eval_info.json").read_text())
    assert eval_info["protocol"]["embodiment"] == "inspire_left" and eval_info["aggregated"]["n_episodes"] >= 1
    assert eval_info["protocol"]["gripper_command"] == "as the policy regressed it" and (root / "report.md").exists()
    checkpoint = root / "policies" / "detpool" / "checkpoints" / "last"
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["embodiment"] == "inspire_left" and config["policy"]["action_dim"] == 12

    demos = DemoDataset(root / "demos", image_size=64)
    frame = demos.load_episode(demos.episode_ids[0])
    obs = {wire.STATE_KEY: frame["state"][0]}
    for camera in frame["rgb"]:
        obs[wire.IMAGE_KEY.format(camera=camera)] = frame["rgb"][camera][0]
        obs[wire.MASK_KEY.format(camera=camera)] = frame["mask"][camera][0]
    reply = PolicySession(load_policy_runner(checkpoint), 8).infer(obs)
    chunk = config["policy"]["chunk"]
    assert np.shape(reply["actions"]) == (chunk, 12) and np.all(np.isfinite(reply["actions"]))


def test_paper_profile_demands_an_encoder_checkpoint(tmp_path):
    run = pipeline.Run("paper", tmp_path)
    with pytest.raises(ValueError, match="--encoder-init"):
        pipeline.step_pretrain(pipeline.PROFILES["paper"], run, pipeline.PipelineConfig(profile="paper"), fresh=True)
    with pytest.raises(RuntimeError, match="has not finished"):
        run.outputs("demos")


@pytest.mark.sim
@pytest.mark.slow
def test_smoke_pipeline_runs_every_step_and_resumes(tmp_path_factory):
    env = smoke_env(tmp_path_factory)
    first = run_smoke_pipeline(env)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    root = Path(env["LEGO_DATA"]) / "runs" / "smoke"
    records = {s: json.loads((root / "steps" / f"{s}.json").read_text()) for s in pipeline.STEPS}
    report = (root / "report.md").read_text()
    assert "| Ours - Det Pooling |" in report and "56.63" in report and "Where the time went" in report
    for pooling in pipeline.PROFILES["smoke"].poolings:
        info = json.loads((root / "eval" / pooling / "eval_info.json").read_text())
        assert len(info["per_episode"]) == 2 and "pc_success" in info["aggregated"]
        assert Path(records["train"]["outputs"]["checkpoints"][pooling], "model.safetensors").exists()
    assert (root / "figures" / "poolings.png").exists()

    again = run_smoke_pipeline(env)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("skipping") == len(pipeline.STEPS)
    assert json.loads((root / "steps" / "eval.json").read_text())["finished_at"] == records["eval"]["finished_at"]


@pytest.mark.sim
@pytest.mark.slow
def test_evaluation_feeds_the_policy_what_training_saw(tmp_path_factory):
    """Reset the eval env like demo 0: same images, masks, state, and the runner's features equal the cache's."""
    import numpy as np

    from lego_min.policy.runner import load_policy_runner
    from lego_min.sim.dataset import DemoDataset
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.observation import observe
    from lego_min.vision import FeatureCache

    env_vars = smoke_env(tmp_path_factory)
    root = Path(env_vars["LEGO_DATA"]) / "runs" / "smoke"
    if not (root / "steps" / "train.json").exists():
        assert run_smoke_pipeline(env_vars).returncode == 0
    run = pipeline.Run("smoke", root)
    demo = json.loads((root / "demos" / "trajectories.json").read_text())["episodes"][0]
    runner = load_policy_runner(Path(run.outputs("train")["checkpoints"]["detpool"]))
    size = runner.config["features"]["image_size"]
    stored = DemoDataset(root / "demos", image_size=size).load_episode(demo["episode_id"])
    env = make_env(ObjectSpec.from_dict(demo["env_kwargs"]["obj"]), SceneConfig(image_size=size, cameras=runner.cameras))
    try:
        obs, _ = env.reset(**demo["reset_kwargs"])
        live = observe(env, obs)
    finally:
        env.close()
    for cam in runner.cameras:
        assert np.array_equal(live.rgb[cam], stored["rgb"][cam][0]) and np.array_equal(live.mask[cam], stored["mask"][cam][0])
    np.testing.assert_allclose(live.state, stored["state"][0], atol=1e-6)
    cached = FeatureCache(run.outputs("features")["caches"]["detpool"]).load_episode(demo["episode_id"])["features"][0]
    np.testing.assert_allclose(runner.encode(live.rgb, live.mask).numpy(), cached, atol=1e-4)


class DemoReplayRunner:
    """An oracle 'policy' with PolicyRunner's interface: at step t it predicts the demo's actions t .. t+K-1."""

    cameras = ("left", "right")

    def __init__(self, actions, chunk=16):
        self.actions, self.chunk, self.t = actions, chunk, 0

    def reset(self):
        self.t = 0

    def encode(self, rgb, mask):
        return None

    def observe_features(self, features, state):  # a step between replans: the history moves on
        self.t += 1

    def act_features(self, features, state):
        window = self.actions[self.t : self.t + self.chunk]
        window = np.concatenate([window, np.repeat(window[-1:], self.chunk - len(window), axis=0)])
        self.t += 1
        return window


@pytest.mark.sim
@pytest.mark.slow
def test_run_episode_succeeds_when_the_chunks_are_the_demo(tmp_path_factory):
    """Open-loop chunks of the demo's own actions, executed 8 at a time, lift the toy: success is detected."""
    from lego_min.policy.evaluation import run_episode
    from lego_min.sim.dataset import DemoDataset
    from lego_min.sim.env import Placement, SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec

    env_vars = smoke_env(tmp_path_factory)
    root = Path(env_vars["LEGO_DATA"]) / "runs" / "smoke"
    if not (root / "steps" / "demos.json").exists():
        assert run_smoke_pipeline(env_vars).returncode == 0
    demo = json.loads((root / "demos" / "trajectories.json").read_text())["episodes"][0]
    actions = DemoDataset(root / "demos", image_size=64).load_episode(demo["episode_id"])["action"]
    env = make_env(ObjectSpec.from_dict(demo["env_kwargs"]["obj"]), SceneConfig(image_size=64, cameras=("left", "right")),
                   max_episode_steps=len(actions) + 10)
    try:
        placement = Placement.coerce(demo["reset_kwargs"]["options"]["placement"])
        result = run_episode(env, DemoReplayRunner(actions), placement, demo["reset_kwargs"]["seed"],
                             execute_steps=8, max_steps=len(actions) + 5)
        short = run_episode(env, DemoReplayRunner(actions), placement, demo["reset_kwargs"]["seed"],
                            execute_steps=8, max_steps=len(actions) // 3)
        broken = actions.copy()
        broken[10:] = np.nan  # a policy that answers NaN (or a simulation that diverged) from step 10 on
        nan = run_episode(env, DemoReplayRunner(broken), placement, demo["reset_kwargs"]["seed"],
                          execute_steps=8, max_steps=len(actions))
    finally:
        env.close()
    assert result["success"] and result["steps"] <= len(actions)
    assert not short["success"] and short["steps"] == len(actions) // 3  # the time limit ends a trial
    assert not nan["success"] and nan["steps"] == 10 and nan["diverged"] is False  # a failed trial, not a crash


def test_a_step_reruns_only_when_a_size_it_depends_on_changes():
    course = json.loads(json.dumps(pipeline.dataclasses.asdict(pipeline.PROFILES["course"])))
    faster = {**course, "eval_workers": 8, "collect_workers": 8, "threads": 2, "notes": "other"}
    assert all(pipeline._same_sizes(course, faster, step) for step in pipeline.STEPS)
    fewer_episodes = {**course, "episodes_per_object": 4}
    assert pipeline._same_sizes(course, fewer_episodes, "demos") and pipeline._same_sizes(course, fewer_episodes, "train")
    assert not pipeline._same_sizes(course, fewer_episodes, "eval")
    assert not pipeline._same_sizes(course, {**course, "mae_steps": 1}, "pretrain")


def test_adding_poolings_keeps_the_ones_already_made():
    """`--poolings detpool mean cls attn` after a `detpool mean` run trains and evaluates only cls and attn:
    the existing policies and their (test set) evaluations are resumed, not redone."""
    two = {**json.loads(json.dumps(pipeline.dataclasses.asdict(pipeline.PROFILES["course"]))), "poolings": ["detpool", "mean"]}
    four = {**two, "poolings": ["detpool", "mean", "cls", "attn"]}
    for step in ("features", "train", "eval"):
        assert not pipeline._same_sizes(two, four, step) and pipeline._only_poolings_added(two, four, step)
    assert not pipeline._only_poolings_added(four, two, "train")  # removing one is a change
    assert not pipeline._only_poolings_added(two, {**four, "history": 8}, "train")  # and so is anything else
    assert not pipeline._only_poolings_added(two, four, "demos")


@pytest.mark.sim
@pytest.mark.slow
def test_oracle_trains_from_the_demos_states_and_sees_the_same_at_evaluation(tmp_path_factory, tmp_path):
    """The oracle's training input (recorded env states) equals what its encoder reads from the live env."""
    import numpy as np

    from lego_min.policy import PolicyConfig, TrainConfig, train
    from lego_min.policy.evaluation import EvalConfig, evaluate
    from lego_min.policy.runner import load_policy_runner
    from lego_min.experiments.anchor import object_positions
    from lego_min.policy.oracle import ORACLE_DIM, OracleFeatures
    from lego_min.sim.env import ROBOT_BASE_XYZ, SceneConfig, make_env
    from lego_min.sim.observation import first_env_numpy
    from lego_min.sim.objects import ObjectSpec
    from lego_min.vision import FeatureCache

    env_vars = smoke_env(tmp_path_factory)
    root = Path(env_vars["LEGO_DATA"]) / "runs" / "smoke"
    if not (root / "steps" / "features.json").exists():
        assert run_smoke_pipeline(env_vars).returncode == 0
    run = pipeline.Run("smoke", root)
    cache = Path(run.outputs("features")["caches"]["detpool"])
    checkpoint = train(TrainConfig(features=cache, out=tmp_path / "oracle", oracle=True, preset="tiny", steps=5,
                                   batch_size=8, policy=PolicyConfig(history=4, chunk=8), progress=False))
    demo = json.loads((root / "demos" / "trajectories.json").read_text())["episodes"][0]
    trained_on = OracleFeatures(FeatureCache(cache)).load_episode(str(demo["episode_id"]))["features"]
    assert trained_on.shape[1:] == (1, ORACLE_DIM)

    runner = load_policy_runner(checkpoint)
    assert runner.cameras == ("left",) and runner.encoder.pooling == "oracle"
    env = make_env(ObjectSpec.from_dict(demo["env_kwargs"]["obj"]), SceneConfig(image_size=64, cameras=runner.cameras))
    try:
        env.reset(**demo["reset_kwargs"])
        runner.encoder.bind(env)
        live = runner.encode({"left": np.zeros((64, 64, 3), np.uint8)}, {"left": np.zeros((64, 64), bool)})
        live_com = first_env_numpy(env.unwrapped._object_com()).astype(float)
    finally:
        env.close()
    np.testing.assert_allclose(live.numpy()[0], trained_on[0, 0], atol=1e-4)
    # the tcp-anchored mode reads the same object from the dataset, in the robot's base frame
    recorded = object_positions(FeatureCache(cache), [str(demo["episode_id"])])[str(demo["episode_id"])]
    np.testing.assert_allclose(recorded + np.asarray(ROBOT_BASE_XYZ), live_com, atol=1e-3)

    info = evaluate(EvalConfig(checkpoint=checkpoint, objects=("toy:val_003",), episodes_per_object=1, max_steps=4,
                               out=tmp_path / "eval", record_per_object=0))
    (episode,) = info["per_episode"]
    assert episode["object_id"] == "toy:val_003" and episode["steps"] == 4 and not episode["success"]
    assert "is_grasping" in info["protocol"]["success"]
