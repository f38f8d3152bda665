"""The target's position from the two tabletop cameras' masks (lego_min.sim.stereo), and the codec anchored on it."""

import numpy as np
import pytest

from lego_min.sim.stereo import mask_anchor, mask_centroid, tabletop_cameras, triangulate


def test_a_point_projected_into_both_cameras_triangulates_back():
    cameras = tabletop_cameras(128)
    point = np.array([0.04, -0.03, 0.025])
    pixels = {name: camera.project(point) for name, camera in cameras.items()}
    assert all(0 < p[0] < 128 and 0 < p[1] < 128 for p in pixels.values())  # the workspace is in view
    np.testing.assert_allclose(triangulate(cameras, pixels), point, atol=1e-9)
    with pytest.raises(ValueError, match="two cameras"):
        triangulate(cameras, {"left": pixels["left"]})


def test_a_disk_mask_has_its_centre_as_centroid_and_an_empty_one_none():
    v, u = np.mgrid[:64, :64]
    disk = (u + 0.5 - 20.0) ** 2 + (v + 0.5 - 30.0) ** 2 < 36
    np.testing.assert_allclose(mask_centroid(disk), [20.0, 30.0], atol=1e-9)
    assert mask_centroid(np.zeros((8, 8), bool)) is None
    assert mask_anchor({"left": disk, "right": np.zeros((64, 64), bool)}, 64) is None


def test_the_mask_anchored_codec_takes_its_anchor_once_per_episode():
    from lego_min.policy.anchored_actions import MaskAnchoredCodec
    from lego_min.sim.env import ROBOT_BASE_XYZ

    cameras = tabletop_cameras(64)
    masks = {}
    for name, camera in cameras.items():  # a small blob around where a point projects
        u0, v0 = camera.project([0.02, 0.05, 0.03])
        v, u = np.mgrid[:64, :64]
        masks[name] = (u + 0.5 - u0) ** 2 + (v + 0.5 - v0) ** 2 < 9
    codec = MaskAnchoredCodec.from_config({"action_codec": MaskAnchoredCodec(64).to_dict()})
    codec.start_episode()
    codec.see_masks(masks)
    np.testing.assert_allclose(codec.anchor + np.asarray(ROBOT_BASE_XYZ), [0.02, 0.05, 0.03], atol=2e-3)
    first = codec.anchor.copy()
    codec.see_masks({name: np.roll(m, 5, axis=1) for name, m in masks.items()})  # the object pushed: kept
    np.testing.assert_allclose(codec.anchor, first)
    assert codec.policy_state(np.zeros(8, np.float32), None).shape == (11,)
    codec.start_episode()
    assert codec.anchor is None


@pytest.mark.sim
@pytest.mark.slow
def test_the_camera_model_is_maniskills_and_a_ball_is_found_where_it_lies():
    from lego_min.rendering import configure_vulkan
    from lego_min.sim.env import SceneConfig, make_env
    from lego_min.sim.objects import ObjectSpec
    from lego_min.sim.observation import observe

    configure_vulkan()
    env = make_env(ObjectSpec.ycb("056_tennis_ball"), SceneConfig(image_size=64, cameras=("left", "right")))
    obs, _ = env.reset(seed=3, options={"placement": (0.05, -0.03, 0.0)})
    observation = observe(env, obs)
    cameras = tabletop_cameras(64)
    point = np.array([0.05, -0.03, 0.03])
    for name, params in observation.camera_params.items():
        camera_point = params["extrinsic_cv"] @ np.append(point, 1.0)
        uv = params["intrinsic_cv"] @ camera_point[:3]
        np.testing.assert_allclose(cameras[name].project(point), uv[:2] / uv[2], atol=1e-3)
    anchor = mask_anchor(observation.mask, 64)
    env.close()
    assert np.linalg.norm(anchor[:2] - [0.05, -0.03]) < 0.005 and 0.015 < anchor[2] < 0.045


def test_until_both_cameras_see_the_target_the_anchor_is_where_they_aim():
    from lego_min.policy.anchored_actions import MaskAnchoredCodec
    from lego_min.sim.env import ROBOT_BASE_XYZ
    from lego_min.sim.panda import REST_QPOS
    from lego_min.sim.stereo import CAMERA_TARGET_HEIGHT

    codec = MaskAnchoredCodec(64)
    codec.start_episode()
    codec.see_masks({"left": np.zeros((64, 64), bool), "right": np.zeros((64, 64), bool)})
    assert codec.anchor is None
    state = np.append(np.asarray(REST_QPOS[:7], np.float32), np.float32(0.08))
    aim = np.array([0.0, 0.0, CAMERA_TARGET_HEIGHT]) - np.asarray(ROBOT_BASE_XYZ)
    from lego_min.sim.panda import panda_tcp_poses

    hand = panda_tcp_poses(state[None, :7])[0, :3, 3]
    np.testing.assert_allclose(codec.policy_state(state, None)[8:], hand - aim, atol=1e-5)  # the hand from the aim point
    chunk = np.zeros((2, 8), np.float32)
    chunk[:, :3] = [0.0, 0.0, 0.2]  # 20 cm above the aim point
    chunk[:, 3:7] = [0.0, 1.0, 0.0, 0.0]
    joints = codec.decode(chunk, state)  # no anchor yet: decoded around the aim point instead of failing
    assert joints.shape == (2, 8) and np.all(np.isfinite(joints)) and np.allclose(aim[:2], [0.615, 0.0])
