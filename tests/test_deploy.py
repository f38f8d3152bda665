"""Chapter 7a: the policy server, its wire format, the safety layer, the robots, and the loop end to end."""

import asyncio
import json
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import numpy as np
import pytest

from helpers import free_port

from lego_min.deploy import wire
from lego_min.sim.panda import panda_tcp_position
from lego_min.deploy.safety import PANDA_JOINT_MAX, SafetyLayer, SafetyLimits
from lego_min.paths import REPO_ROOT
from helpers import make_tiny_checkpoint

REST = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4], np.float32)  # LegoPick's start
SIZE = 64  # the tiny checkpoint's image size


# ---- the wire format -------------------------------------------------------------------------------------


def test_wire_format_is_openpis_both_ways():
    from openpi_client import msgpack_numpy

    message = {"observation/image/left": np.arange(24, dtype=np.uint8).reshape(2, 4, 3), "f": np.float32(1.5),
               "state": np.linspace(0, 1, 8).astype(np.float64), "mask": np.eye(3, dtype=bool), "type": "infer", "n": 3}
    for decoded in (msgpack_numpy.unpackb(wire.packb(message)), wire.unpackb(msgpack_numpy.packb(message))):
        assert set(decoded) == set(message)
        for key, value in message.items():
            if isinstance(value, np.ndarray):
                assert decoded[key].dtype == value.dtype and np.array_equal(decoded[key], value)
            else:
                assert decoded[key] == value
    with pytest.raises(wire.WireError, match="msgpack"):
        wire.unpackb(b"\xc1 not msgpack")
    with pytest.raises(wire.WireError, match="map"):
        wire.unpackb(wire.packb([1, 2]))


def _observation(size=SIZE, joints=REST, gripper=0.08, masks=True):
    rng = np.random.default_rng(0)
    obs = {wire.IMAGE_KEY.format(camera=c): rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in ("left", "right")}
    if masks:
        for c in ("left", "right"):
            m = np.zeros((size, size), bool)
            m[20:40, 24:44] = True
            obs[wire.MASK_KEY.format(camera=c)] = m
    obs[wire.JOINTS_KEY] = np.asarray(joints, np.float32)
    obs[wire.GRIPPER_KEY] = np.array([gripper], np.float32)
    return obs


BAD_OBSERVATIONS = {
    "a missing camera": (lambda o: o.pop("observation/image/right"), "observation/image/right: missing"),
    "a wrong image shape": (lambda o: o.update({"observation/image/left": np.zeros((48, 64, 3), np.uint8)}),
                            "observation/image/left: expected shape (64, 64, 3)"),
    "a float image": (lambda o: o.update({"observation/image/left": np.zeros((64, 64, 3), np.float32)}),
                      "observation/image/left: expected dtype uint8"),
    "a NaN joint": (lambda o: o.update({wire.JOINTS_KEY: np.array([0, np.nan, 0, -2, 0, 2, 0.8], np.float32)}),
                    "observation/joint_position: NaN"),
    "six joints": (lambda o: o.update({wire.JOINTS_KEY: np.zeros(6, np.float32)}), "observation/joint_position: expected 7"),
    "no gripper": (lambda o: o.pop(wire.GRIPPER_KEY), "observation/gripper_position: missing"),
    "an empty mask array": (lambda o: o.update({"observation/mask/left": np.zeros((0,), bool)}),
                            "observation/mask/left: the mask array is empty"),
    "a missing mask": (lambda o: o.pop("observation/mask/left"), "observation/mask/left: missing"),
    "an image as a string": (lambda o: o.update({"observation/image/left": "left.png"}),
                             "observation/image/left: expected uint8"),
}


@pytest.mark.parametrize("case", sorted(BAD_OBSERVATIONS))
def test_bad_observations_name_the_field(case):
    spec = wire.ObservationSpec(("left", "right"), SIZE, masks_required=True)
    change, expected = BAD_OBSERVATIONS[case]
    obs = _observation()
    change(obs)
    with pytest.raises(wire.WireError) as error:
        spec.parse(wire.unpackb(wire.packb(obs)))
    assert expected in str(error.value)


def test_an_occluded_target_is_a_legal_observation():
    spec = wire.ObservationSpec(("left", "right"), SIZE, masks_required=True)
    obs = _observation()
    obs["observation/mask/left"][:] = False  # the hand hides the toy from the left camera
    rgb, mask, state = spec.parse(obs)
    assert not mask["left"].any() and mask["right"].any() and state.shape == (8,)


# ---- the server, in this process ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return make_tiny_checkpoint(tmp_path_factory.mktemp("deploy"), image_size=SIZE)


def _serve_in_thread(runner, checkpoint):
    """A PolicyServer on a free port in a background thread; returns (url, server, stop)."""
    from lego_min.deploy.server import PolicyServer

    server = PolicyServer(runner, checkpoint, execute_steps=4)
    loop = asyncio.new_event_loop()
    ready, stop = asyncio.Event(), asyncio.Event()
    thread = threading.Thread(target=lambda: loop.run_until_complete(server.serve("127.0.0.1", 0, ready, stop)), daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not ready.is_set() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ready.is_set(), "the policy server did not start"

    def shutdown():
        loop.call_soon_threadsafe(stop.set)
        thread.join(timeout=10)

    return f"ws://127.0.0.1:{server.port}", server, shutdown


@pytest.fixture(scope="module")
def served(checkpoint):
    """The tiny checkpoint served in this process; yields (url, server)."""
    from lego_min.deploy.server import warm_up
    from lego_min.policy.runner import load_policy_runner

    runner = load_policy_runner(checkpoint)
    warm_up(runner)
    url, server, shutdown = _serve_in_thread(runner, checkpoint)
    yield url, server
    shutdown()


def _state(obs):
    return np.concatenate([obs[wire.JOINTS_KEY], obs[wire.GRIPPER_KEY]])


def test_a_server_that_segments_fills_in_the_masks_a_client_did_not_send(checkpoint):
    from lego_min.deploy.server import PolicySession, segmenter_from_name
    from lego_min.policy.runner import load_policy_runner

    session = PolicySession(load_policy_runner(checkpoint), 4, segmenter_from_name("color:blue"))
    obs = _observation()
    obs.pop("observation/mask/right")  # the left camera's mask comes from the client, the right one's from the server
    obs["observation/image/right"] = np.full((SIZE, SIZE, 3), 150, np.uint8)  # a grey table, no toy in view
    reply = session.infer(obs)
    assert reply["visible"] == {"left": True, "right": False}
    obs["observation/image/right"][10:20, 10:20] = (31, 102, 204)  # a blue toy
    assert session.infer(obs)["visible"] == {"left": True, "right": True}
    assert session.spec.masks_required is False


def test_metadata_and_health_check(served):
    from lego_min.deploy.client import PolicyClient

    url, server = served
    with urllib.request.urlopen(url.replace("ws://", "http://") + "/healthz", timeout=5) as answer:
        assert answer.status == 200 and answer.read() == b"OK\n"
    with PolicyClient(url) as client:
        meta = client.metadata
    assert meta["cameras"] == ["left", "right"] and meta["image_size"] == SIZE
    assert meta["history"] == 4 and meta["chunk"] == 8 and meta["execute_steps"] == 4 and meta["masks"] == "client"
    assert wire.JOINTS_KEY in meta["observation_keys"] and "rad" in meta["state"]


def test_the_served_policy_is_the_runner_with_its_open_loop_schedule(served, checkpoint):
    from lego_min.deploy.client import PolicyClient
    from lego_min.policy.evaluation import chunk_schedule
    from lego_min.policy.runner import load_policy_runner

    url, _ = served
    runner = load_policy_runner(checkpoint)
    rng = np.random.default_rng(1)
    with PolicyClient(url) as client:
        assert client.reset(execute_steps=3)["execute_steps"] == 3
        chunk = None
        for t in range(7):
            obs = _observation(joints=REST + 0.02 * rng.normal(size=7).astype(np.float32))
            rgb = {c: obs[wire.IMAGE_KEY.format(camera=c)] for c in ("left", "right")}
            mask = {c: obs[wire.MASK_KEY.format(camera=c)] for c in ("left", "right")}
            reply = client.infer(rgb, _state(obs), mask)
            prediction = runner.act(rgb, mask, _state(obs))  # the same policy, in this process
            _, index = chunk_schedule(t, 3)
            chunk = prediction if index == 0 else chunk
            assert reply["step"] == t and reply["chunk_step"] == t - index
            np.testing.assert_allclose(reply["actions"], chunk, atol=1e-5)
            np.testing.assert_allclose(reply["action"], chunk[index], atol=1e-5)
            assert reply["visible"] == {"left": True, "right": True} and reply["server_timing"]["infer_ms"] > 0
        assert client.reset()["episode"] == 1  # a new episode forgets the history


def test_bad_input_gets_an_error_and_the_connection_stays_up(served):
    from lego_min.deploy.client import PolicyClient, ServerError

    url, _ = served
    with PolicyClient(url) as client:
        for case, (change, expected) in BAD_OBSERVATIONS.items():
            obs = _observation()
            change(obs)
            client._ws.send(wire.packb(obs))
            answer = client._ws.recv(timeout=10)
            assert isinstance(answer, str) and expected in answer, case
        for frame, expected in ((wire.packb({"type": "teleport"}), "type: unknown message type 'teleport'"),
                                ("hello", "expected a binary msgpack frame"),
                                (b"\xc1\xc1", "not a msgpack message"),
                                (wire.packb({"type": "reset", "execute_steps": 99}), "execute_steps: 99 is longer")):
            client._ws.send(frame)
            answer = client._ws.recv(timeout=10)
            assert isinstance(answer, str) and expected in answer
        with pytest.raises(ServerError, match="execute_steps: expected a positive integer"):
            client.reset(execute_steps=0)
        obs = _observation()  # and after all that, a good observation is answered
        reply = client.infer({c: obs[wire.IMAGE_KEY.format(camera=c)] for c in ("left", "right")}, _state(obs),
                             {c: obs[wire.MASK_KEY.format(camera=c)] for c in ("left", "right")})
        assert reply["actions"].shape == (8, 8) and reply["step"] == 0


def test_openpi_client_speaks_to_the_server_unchanged(served):
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    url, _ = served
    host, port = url.removeprefix("ws://").split(":")
    policy = WebsocketClientPolicy(host, int(port))
    assert policy.get_server_metadata()["cameras"] == ["left", "right"]
    first = policy.infer(_observation())
    assert first["actions"].shape == (8, 8) and first["action"].shape == (8,) and first["step"] == 0
    with pytest.raises(RuntimeError, match="observation/joint_position"):
        policy.infer(_observation(joints=np.zeros(6)))
    assert policy.infer(_observation())["step"] == 1  # the bad one changed nothing
    policy._ws.close()


def test_a_second_robot_is_told_the_server_is_busy(served):
    from lego_min.deploy.client import PolicyClient, ServerError

    url, _ = served
    with PolicyClient(url):
        with pytest.raises(ServerError, match="serving another robot"):
            PolicyClient(url)


def test_deploy_without_a_server_says_so_within_seconds(tmp_path, capsys):
    from lego_min.cli import main

    url = f"ws://127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    code = main(["deploy", "--server", url, "--objects", "061_foam_brick", "--connect-timeout", "1",
                 "--out", str(tmp_path / "deploy")])
    err = capsys.readouterr().err
    assert code == 2 and time.monotonic() - t0 < 10, err
    assert f"no policy server answers at {url}" in err and "--connect-timeout" in err and "Traceback" not in err
    assert not (tmp_path / "deploy" / "deploy_info.json").exists()


def test_deploy_against_a_busy_server_says_so(served, tmp_path, capsys):
    from lego_min.cli import main
    from lego_min.deploy.client import PolicyClient

    url, _ = served
    with PolicyClient(url):  # another robot holds the server
        code = main(["deploy", "--server", url, "--objects", "061_foam_brick", "--out", str(tmp_path / "deploy")])
    err = capsys.readouterr().err
    assert code == 2 and "is serving another robot" in err and url in err and "Traceback" not in err, err


def test_serve_on_a_port_in_use_says_so(checkpoint, capsys):
    import socket

    from lego_min.cli import main

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        code = main(["serve", "--checkpoint", str(checkpoint), "--host", "127.0.0.1", "--port", str(port)])
    err = capsys.readouterr().err
    assert code == 2 and f"cannot listen on 127.0.0.1:{port}" in err and "--port" in err, err


def test_deploy_writes_under_lego_data_by_default(monkeypatch, tmp_path):
    from lego_min.deploy.loop import DeployConfig, output_folder

    monkeypatch.setenv("LEGO_DATA", str(tmp_path))
    assert output_folder(DeployConfig()) == tmp_path / "deploy"
    assert output_folder(DeployConfig(out=tmp_path / "mine")) == tmp_path / "mine"


def test_an_internal_error_ends_the_session_instead_of_serving_from_a_broken_history(checkpoint):
    from lego_min.deploy.client import ConnectionLost, PolicyClient, ServerError
    from lego_min.policy.runner import load_policy_runner

    class BrokenRunner:
        def __init__(self, runner):
            self._runner = runner

        def __getattr__(self, name):
            return getattr(self._runner, name)

        def act_features(self, *args):
            raise RuntimeError("a bug inside inference")

    url, _, shutdown = _serve_in_thread(BrokenRunner(load_policy_runner(checkpoint)), checkpoint)
    try:
        with PolicyClient(url) as client:
            client.reset(execute_steps=4)
            obs = _observation()
            rgb = {c: obs[wire.IMAGE_KEY.format(camera=c)] for c in ("left", "right")}
            masks = {c: obs[wire.MASK_KEY.format(camera=c)] for c in ("left", "right")}
            with pytest.raises(ServerError, match="a bug inside inference"):
                client.infer(rgb, _state(obs), masks)
            with pytest.raises(ConnectionLost):  # closed with 1011: the session cannot serve again
                client.infer(rgb, _state(obs), masks)
        with PolicyClient(url):  # and the server takes the next robot
            pass
    finally:
        shutdown()


def test_deploy_never_mixes_two_policies_or_two_settings_in_one_folder(tmp_path, served):
    from lego_min.deploy.loop import POLICY_FILE, DeployConfig, _check_same_run, _check_writable, _run_record
    from lego_min.errors import UserError

    url, server = served
    assert server.metadata["weights"] and len(server.metadata["weights"]) == 64  # the server says which weights it runs
    record = _run_record(DeployConfig(server=url), server.metadata)
    (tmp_path / "episodes").mkdir()
    _check_same_run(tmp_path, record)  # first use: nothing recorded yet, and the check itself writes nothing
    assert not (tmp_path / POLICY_FILE).exists()
    (tmp_path / POLICY_FILE).write_text(json.dumps(record))
    _check_same_run(tmp_path, record)  # the same policy and settings resume
    with pytest.raises(UserError, match="holds episodes of another policy"):
        _check_same_run(tmp_path, _run_record(DeployConfig(server=url), {**server.metadata, "weights": "0" * 64}))
    for change in (dict(seed=1), dict(max_steps=50), dict(execute_steps=4)):  # each changes a trial's outcome
        with pytest.raises(UserError, match=f"other settings: {next(iter(change))}"):
            _check_same_run(tmp_path, _run_record(DeployConfig(server=url, **change), server.metadata))
    older = tmp_path / "older"
    (older / "episodes").mkdir(parents=True)
    (older / "episodes.jsonl").write_text("")
    with pytest.raises(UserError, match="no policy.json"):
        _check_same_run(older, record)
    (tmp_path / "blocked").write_text("a file where the episodes folder should be")
    with pytest.raises(UserError, match="cannot write episodes into"):
        _check_writable(tmp_path / "blocked")


def test_a_refused_deploy_writes_nothing_and_a_second_deploy_into_one_folder_is_refused(tmp_path, served):
    from lego_min.deploy.loop import DeployConfig, deploy
    from lego_min.errors import FolderBusyError, UserError
    from lego_min.locks import FolderLock

    url, _ = served
    out = tmp_path / "run"
    with pytest.raises(UserError, match="runs inspire_left policies"):  # the server serves a Panda policy
        deploy(DeployConfig(server=url, robot="h12", h12_cameras=("0", "1"), h12_calibration=(0.3, 0.2, -0.2, 0.0),
                            out=out, objects=("061_foam_brick",), episodes_per_object=1))
    assert not out.exists()
    out.mkdir()
    with FolderLock(out, "lego-min deploy"):  # another deploy is writing there
        with pytest.raises(FolderBusyError, match="is being written by"):
            deploy(DeployConfig(server=url, out=out, objects=("061_foam_brick",), episodes_per_object=1, max_steps=2))
    assert not (out / "policy.json").exists()


def test_serve_refuses_bad_options_before_loading(tmp_path):
    from lego_min.cli import main

    assert main(["serve", "--checkpoint", str(tmp_path)]) == 2
    with pytest.raises(ValueError, match="segmenter"):
        from lego_min.deploy.server import segmenter_from_name

        segmenter_from_name("sam")


# ---- the safety layer -----------------------------------------------------------------------------------


def _measured(joints=REST, gripper=0.08):
    return np.concatenate([joints, [gripper]]).astype(np.float32)


def test_commands_inside_every_limit_pass_unchanged():
    layer = SafetyLayer()
    for t in range(5):  # a slow descent, as a demo would command it
        target = REST + np.array([0, 0.02, 0, -0.02, 0, 0.02, 0]) * (t + 1)
        sent, events = layer.filter(np.concatenate([target, [1.0]]), _measured(REST + 0.01 * t), t)
        assert events == [] and np.allclose(sent[:7], target, atol=1e-6) and sent[7] == 1.0


@pytest.mark.parametrize("limit, command, expect", [
    ("joint_limit", lambda: np.r_[REST[:3], -0.01, REST[4:]], "q4 -0.010 -> -0.070"),
    ("velocity", lambda: REST + np.r_[0, 0.3, 0, 0, 0, 0, 0], "q2"),
    ("nonfinite", lambda: np.r_[REST[:6], np.nan], "NaN"),
])
def test_each_limit_fires_and_says_so(limit, command, expect):
    layer = SafetyLayer()
    sent, events = layer.filter(np.r_[command(), 0.7], _measured(), step=3)
    assert [e.limit for e in events][:1] == [limit] and expect in events[0].detail and events[0].step == 3
    assert np.all(np.isfinite(sent)) and np.all(sent[:7] <= np.asarray(PANDA_JOINT_MAX) + 1e-6)
    if limit == "velocity":
        assert sent[1] == pytest.approx(REST[1] + 0.15, abs=1e-6)  # moved as far as allowed, no further
    if limit == "nonfinite":
        assert np.allclose(sent[:7], REST)  # held where it is


def test_lead_limit_when_the_arm_is_stopped_far_from_its_command():
    layer = SafetyLayer()
    stuck = REST.copy()
    command = REST.copy()
    for t in range(4):  # the base joint's command walks on while the arm does not move (blocked by an obstacle)
        command = command + np.r_[0.12, 0, 0, 0, 0, 0, 0]
        sent, events = layer.filter(np.r_[command, 1.0], _measured(stuck), t)
    assert [e.limit for e in events] == ["lead"] and sent[0] == pytest.approx(stuck[0] + 0.35, abs=1e-6)


def test_workspace_box_holds_the_previous_command():
    limits = SafetyLimits(workspace_min=(0.15, -0.45, 0.12))  # a table top 12 cm up in the base frame
    layer = SafetyLayer(limits)
    first, events = layer.filter(np.r_[REST, 1.0], _measured(), 0)  # the rest pose: TCP 17 cm up
    assert events == [] and panda_tcp_position(first[:7])[2] == pytest.approx(0.17, abs=0.005)
    down = REST + np.r_[0, 0.14, 0, 0, 0, 0.1, 0]  # lowers the TCP to 9 cm, under the table
    sent, events = layer.filter(np.r_[down, 1.0], _measured(), 1)
    assert [e.limit for e in events] == ["workspace"] and "outside the box" in events[0].detail
    np.testing.assert_allclose(sent, first)  # the previous command, inside the box, is held


def test_gripper_is_binarised():
    layer = SafetyLayer()
    assert layer.filter(np.r_[REST, 0.3], _measured(), 0)[0][7] == 1.0
    assert layer.filter(np.r_[REST, -0.2], _measured(), 1)[0][7] == -1.0


def test_limits_are_validated():
    with pytest.raises(ValueError, match="max_step_rad"):
        SafetyLimits(max_step_rad=0)
    with pytest.raises(ValueError, match="workspace_min"):
        SafetyLimits(workspace_min=(1, 0, 0), workspace_max=(0.5, 1, 1))


@pytest.mark.sim
@pytest.mark.slow
def test_forward_kinematics_matches_the_simulator():
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.toys import validation_toy_set

    configure_vulkan()
    env = make_env(ObjectSpec.toy(validation_toy_set()[0]), SceneConfig(cameras=()), max_episode_steps=5)
    env.reset(seed=0)
    robot = env.unwrapped.agent.robot
    base = robot.pose.sp.to_transformation_matrix()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = robot.get_qpos()[0].numpy().copy()
        q[:7] = REST + rng.normal(0, 0.4, 7)
        robot.set_qpos(q[None])
        tcp = env.unwrapped.agent.tcp.pose.sp.p
        np.testing.assert_allclose(base[:3, :3] @ panda_tcp_position(q[:7]) + base[:3, 3], tcp, atol=1e-4)
    env.close()


# ---- the robots -----------------------------------------------------------------------------------------


def _droid_observation():
    """The shape of DROID's RobotEnv.get_observation() (droid/robot_env.py): ZED images as BGRA, 720 x 1280."""
    image = np.zeros((720, 1280, 4), np.uint8)
    image[..., 0] = 200  # blue in BGRA
    image[:, :280, 2] = 255  # a red band on the left, cropped away by the centre square
    return {
        "robot_state": {"joint_positions": REST.tolist(), "gripper_position": 0.25, "cartesian_position": [0.5, 0, 0.3, 0, 0, 0]},
        "image": {f"{serial}_{lens}": image.copy() for serial in ("24259877", "24514023", "13062452") for lens in ("left", "right")},
        "timestamp": {"robot_state": {"read_start": time.time() * 1000.0}, "cameras": {}},
    }


def test_droid_observation_mapping():
    from lego_min.deploy.robot import DroidCameras, droid_observation

    cams = DroidCameras(left="24259877", right="24514023", wrist="13062452")
    observation = droid_observation(_droid_observation(), cams, image_size=SIZE)
    assert set(observation.images) == {"left", "right", "wrist"}
    left = observation.images["left"]
    assert left.shape == (SIZE, SIZE, 3) and left.dtype == np.uint8
    assert left[..., 2].mean() > 190 and left[..., 0].max() == 0  # BGR -> RGB, the red band cropped off
    np.testing.assert_allclose(observation.joint_positions, REST)
    assert observation.gripper_opening == pytest.approx(0.75 * 0.08)  # 0 open .. 1 closed -> metres of opening
    assert abs(observation.timestamp - time.monotonic()) < 1.0
    missing = _droid_observation()
    del missing["image"]["24514023_left"]
    with pytest.raises(KeyError, match="24514023_left"):
        droid_observation(missing, cams, SIZE)
    with pytest.raises(KeyError, match="robot_state"):
        droid_observation({"image": {}}, cams, SIZE)


def test_droid_command_mapping_and_lazy_import():
    from lego_min.deploy.robot import DroidCameras, DroidRobot, droid_command

    command = droid_command(np.r_[REST, 1.0])
    assert command.shape == (8,) and command[7] == 0.0 and np.allclose(command[:7], REST)  # open
    assert droid_command(np.r_[REST, -1.0])[7] == 1.0  # closed
    with pytest.raises(ImportError, match="DROID's software"):
        DroidRobot(DroidCameras("a", "b", "c"))


def test_colour_threshold_segments_a_toy_colour():
    from lego_min.toys.primitives import TOY_COLORS
    from lego_min.vision.masks import ColorThresholdMask

    image = np.full((32, 32, 3), 150, np.uint8)  # a grey table
    image[8:20, 10:24] = (np.asarray(TOY_COLORS["blue"][:3]) * 255).astype(np.uint8)
    image[24:30, 2:8] = (np.asarray(TOY_COLORS["red"][:3]) * 255).astype(np.uint8)
    mask = ColorThresholdMask("blue")(image)
    assert mask[8:20, 10:24].all() and mask.sum() == 12 * 14
    with pytest.raises(ValueError, match="unknown toy colour"):
        ColorThresholdMask("purple")


# ---- end to end: two processes over a localhost websocket -----------------------------------------------


def _start_server(checkpoint, env, *extra):
    server = subprocess.Popen([sys.executable, "-m", "lego_min.cli", "serve", "--checkpoint", str(checkpoint), "--port", "0",
                               "--threads", "1", *extra], cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    deadline = time.monotonic() + 120
    for line in server.stdout:
        if line.startswith("serving "):
            return server, line.split(" on ")[1].split()[0]
        if time.monotonic() > deadline:
            break
    server.kill()
    raise AssertionError("lego-min serve did not start")


@pytest.mark.sim
@pytest.mark.slow
def test_serve_and_deploy_agree_with_eval(checkpoint, tmp_path):
    import os

    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    server, url = _start_server(checkpoint, env)
    try:
        common = ["--objects", "061_foam_brick", "--episodes-per-object", "2", "--max-steps", "12", "--execute-steps", "4"]
        deployed = subprocess.run([sys.executable, "-m", "lego_min.cli", "deploy", "--robot", "sim", "--server", url,
                                   *common, "--out", str(tmp_path / "deploy")], cwd=REPO_ROOT, env=env,
                                  capture_output=True, text=True, timeout=600)
        assert deployed.returncode == 0, deployed.stdout + deployed.stderr
        # Ctrl-C in the middle of an episode: the robot holds, the log says so, the command exits cleanly
        interrupted = subprocess.Popen([sys.executable, "-m", "lego_min.cli", "deploy", "--robot", "sim", "--server", url,
                                        "--objects", "061_foam_brick", "--episodes-per-object", "1", "--max-steps", "400",
                                        "--realtime", "--out", str(tmp_path / "stopped")], cwd=REPO_ROOT, env=env,
                                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        seen = []
        for line in interrupted.stdout:  # wait until the episode runs, then a few seconds more
            seen.append(line)
            if "started" in line:
                break
        time.sleep(1)  # the episode runs in real time for 20 s: one second in, it is mid-episode
        interrupted.send_signal(signal.SIGINT)
        output = "".join(seen) + interrupted.communicate(timeout=120)[0]
        assert interrupted.returncode == 0, output
    finally:
        server.terminate()
        server.wait(timeout=30)
    evaluated = subprocess.run([sys.executable, "-m", "lego_min.cli", "eval", "--checkpoint", str(checkpoint), *common,
                                "--record-per-object", "0", "--out", str(tmp_path / "eval")], cwd=REPO_ROOT, env=env,
                               capture_output=True, text=True, timeout=600)
    assert evaluated.returncode == 0, evaluated.stderr
    deploy_info = json.loads((tmp_path / "deploy" / "deploy_info.json").read_text())
    eval_info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    pairs = [(d["placement"], d["seed"], d["success"], d["steps"]) for d in deploy_info["per_episode"]]
    assert pairs == [(e["placement"], e["seed"], e["success"], e["steps"]) for e in eval_info["per_episode"]]
    assert deploy_info["latency_ms"]["median_of_episode_medians"] > 0
    import h5py

    with h5py.File(tmp_path / "deploy" / "episodes" / "episode_0000.h5") as f:  # the demos' observation layout
        assert f["traj_0/rgb/left"].shape == (12, SIZE, SIZE, 3) and f["traj_0/action"].shape == (12, 8)
    stopped = [json.loads(line) for line in (tmp_path / "stopped" / "episodes.jsonl").read_text().splitlines()]
    assert stopped[0]["interrupted"] and stopped[0]["safety_events"][-1]["limit"] == "stop"
    stopped_info = json.loads((tmp_path / "stopped" / "deploy_info.json").read_text())["aggregated"]
    assert (stopped_info["n_episodes"], stopped_info["n_interrupted"]) == (0, 1)  # kept out of the success rate


@pytest.mark.sim
@pytest.mark.slow
def test_watchdog_holds_the_robot_when_answers_are_late_or_observations_stale(checkpoint, tmp_path):
    from lego_min.deploy.client import PolicyClient
    from lego_min.deploy.loop import DeployConfig, run_deployed_episode
    from lego_min.deploy.robot import SimRobot
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.env import evaluation_grid

    class SlowRunner:
        """The real runner, 50 ms slower per step: a server on an overloaded machine."""

        def __init__(self, runner):
            self._runner = runner

        def __getattr__(self, name):
            return getattr(self._runner, name)

        def encode(self, *args):  # every step encodes (a chunk is predicted only every few)
            time.sleep(0.05)
            return self._runner.encode(*args)

    from lego_min.policy.runner import load_policy_runner

    configure_vulkan()
    url, _, shutdown = _serve_in_thread(SlowRunner(load_policy_runner(checkpoint)), checkpoint)
    robot = SimRobot(SIZE, ("left", "right"), max_steps=6)
    try:
        for limits, why in ((SafetyLimits(max_reply_s=0.01), "did not answer"), (SafetyLimits(max_observation_age_s=1e-9), "old")):
            robot.start("061_foam_brick", evaluation_grid(0)[0], seed=0)
            start = robot.observe().joint_positions.copy()
            config = DeployConfig(max_steps=6, realtime=True, limits=limits, execute_steps=4)
            with PolicyClient(url) as client:
                record, data = run_deployed_episode(robot, client, SafetyLayer(limits), config, ("left", "right"))
            assert {e["limit"] for e in record["safety_events"]} == {"watchdog"} and why in record["safety_events"][0]["detail"]
            np.testing.assert_allclose(data["action"][:, :7], np.repeat(start[None], 6, 0), atol=0.05)  # held near start
    finally:
        robot.close()
        shutdown()


@pytest.mark.sim
@pytest.mark.slow
def test_a_server_that_dies_mid_episode_leaves_the_robot_held_and_the_episode_recorded(checkpoint, tmp_path, capsys):
    """The server goes away after a few answers: the robot holds, the episode is recorded as interrupted (never
    scored), deploy_info.json is written, the command says what to do; the rerun runs that episode again."""
    from lego_min.cli import main
    from lego_min.policy.runner import load_policy_runner

    class DyingRunner:
        """The real runner whose server is stopped from inside its fourth step: a crash mid-episode."""

        def __init__(self, runner):
            self._runner, self.calls, self.shutdown = runner, 0, None

        def __getattr__(self, name):
            return getattr(self._runner, name)

        def encode(self, *args):
            self.calls += 1
            if self.calls == 4:
                threading.Thread(target=self.shutdown, daemon=True).start()
                time.sleep(2)  # the reply never leaves: the server closes the connection first
            return self._runner.encode(*args)

    runner = DyingRunner(load_policy_runner(checkpoint))
    url, _, shutdown = _serve_in_thread(runner, checkpoint)
    runner.shutdown = shutdown
    out = tmp_path / "deploy"
    common = ["--objects", "061_foam_brick", "--episodes-per-object", "1", "--max-steps", "12", "--execute-steps", "4"]
    code = main(["deploy", "--server", url, *common, "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "recorded as interrupted" in err and "Traceback" not in err, err
    record = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert record["interrupted"] and record["steps"] == 3 and record["safety_events"][-1]["limit"] == "server"
    info = json.loads((out / "deploy_info.json").read_text())
    assert info["aggregated"]["n_episodes"] == 0 and info["interrupted"][0]["episode_ix"] == 0
    # the rerun against a live server runs the interrupted episode again and scores it
    url, _, shutdown = _serve_in_thread(load_policy_runner(checkpoint), checkpoint)
    try:
        assert main(["deploy", "--server", url, *common, "--out", str(out)]) == 0
    finally:
        shutdown()
    info = json.loads((out / "deploy_info.json").read_text())
    assert info["aggregated"]["n_episodes"] == 1 and info["interrupted"] == []


@pytest.mark.sim
@pytest.mark.slow
def test_the_arm_returns_to_rest_through_the_safety_layer_between_episodes():
    from lego_min.deploy.loop import REST_TOLERANCE_RAD, return_to_rest
    from lego_min.deploy.robot import SimRobot
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.env import evaluation_grid
    from lego_min.sim.panda import REST_ARM_QPOS

    configure_vulkan()
    robot = SimRobot(SIZE, ("left", "right"), max_steps=400)
    try:
        robot.start("061_foam_brick", evaluation_grid(0)[0], seed=0)
        away = np.asarray(REST_ARM_QPOS) + np.array([0.3, 0.2, -0.2, 0.3, 0.0, -0.2, 0.4])
        for _ in range(30):  # where an episode might have left it, gripper closed
            robot.command(np.concatenate([away, [-1.0]]).astype(np.float32))
        assert np.abs(robot.observe().state[:7] - REST_ARM_QPOS).max() > 0.2
        steps = return_to_rest(robot, SafetyLayer(SafetyLimits()), robot.control_hz, paced=False)
        assert 0 < steps < 400 and np.abs(robot.observe().state[:7] - REST_ARM_QPOS).max() < REST_TOLERANCE_RAD
        assert robot.observe().gripper_opening > 0.07  # open again
    finally:
        robot.close()


def test_a_policy_anchored_on_the_simulators_cameras_runs_only_in_the_simulator():
    """Issue 39: the anchored policy triangulates the target with the simulator's camera placement; a real robot's
    cameras are elsewhere, so deploy refuses it there instead of sending the hand to the wrong place."""
    from lego_min.deploy.loop import DeployConfig, _check_body
    from lego_min.deploy.server import server_metadata
    from lego_min.errors import UserError
    from lego_min.paths import REPO_ROOT
    from lego_min.policy.runner import load_policy_runner

    anchored = REPO_ROOT / "checkpoints" / "course-detpool-anchored"
    meta = server_metadata(load_policy_runner(anchored), anchored, 8, None)
    assert meta["needs_simulator_cameras"] is True
    _check_body(DeployConfig(robot="sim"), meta)
    with pytest.raises(UserError, match="--robot droid has cameras of its own"):
        _check_body(DeployConfig(robot="droid"), meta)
    plain = REPO_ROOT / "checkpoints" / "course-detpool-paper"  # the paper's joint targets
    assert server_metadata(load_policy_runner(plain), plain, 8, None)["needs_simulator_cameras"] is False
    _check_body(DeployConfig(robot="droid"), {"embodiment": "panda"})
