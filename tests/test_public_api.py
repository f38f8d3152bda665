"""The packages' public names are what docs/INTERFACES.md documents: functions and classes, no submodules
passed off as names, one meaning per name."""

import importlib
import inspect
import types

import pytest

PACKAGES = ["lego_min.toys", "lego_min.policy", "lego_min.vision", "lego_min.sim"]


@pytest.mark.parametrize("package", PACKAGES)
def test_all_lists_names_not_submodules(package):
    module = importlib.import_module(package)
    names = getattr(module, "__all__", None)
    assert names, f"{package} has no __all__"
    for name in names:
        value = getattr(module, name)  # every listed name exists
        assert not isinstance(value, types.ModuleType), f"{package}.__all__ lists the submodule {name!r}"


def test_policy_evaluate_is_the_documented_function():
    from lego_min.policy import EvalConfig, evaluate

    assert inspect.isfunction(evaluate)
    assert list(inspect.signature(evaluate).parameters) == ["cfg"]
    assert EvalConfig.__dataclass_fields__["objects"].default == ("ycb16",)


def test_presets_have_one_meaning_per_name():
    from lego_min.policy import POLICY_PRESETS, PolicyConfig, with_preset
    from lego_min.vision import VIT_PRESETS, ViTConfig

    assert all(isinstance(v, ViTConfig) for v in VIT_PRESETS.values())
    config = with_preset(PolicyConfig(history=4), "tiny")
    assert (config.width, config.depth, config.heads, config.history) == (*POLICY_PRESETS["tiny"], 4)
    with pytest.raises(ValueError, match="unknown policy preset"):
        with_preset(PolicyConfig(), "huge")


def test_the_documented_entry_points_take_what_docs_interfaces_says():
    from lego_min.policy import load_policy_runner, train
    from lego_min.policy.package import package_policy
    from lego_min.quickstart import run_quickstart
    from lego_min.sim.env import make_env

    assert list(inspect.signature(train).parameters) == ["config", "source"]
    assert list(inspect.signature(load_policy_runner).parameters) == ["checkpoint_dir", "encoder_checkpoint", "device"]
    assert list(inspect.signature(package_policy).parameters) == ["config"]
    assert list(inspect.signature(run_quickstart).parameters) == ["config"]
    assert list(inspect.signature(make_env).parameters)[:2] == ["obj", "config"]


def test_the_action_codecs_round_trip_and_unknown_ones_are_named():
    import numpy as np

    from lego_min.errors import UserError
    from lego_min.policy.actions import codec_from_checkpoint, codec_names, make_codec

    assert set(codec_names()) >= {"absolute", "delta"}
    rng = np.random.default_rng(0)
    chunk, state = rng.normal(size=(16, 8)).astype(np.float32), rng.normal(size=8).astype(np.float32)
    for name in ("absolute", "delta"):
        codec = make_codec(name)
        target = codec.targets(chunk[None], state[None])[0]
        np.testing.assert_allclose(codec.decode(target, state), chunk, atol=1e-6)  # what the robot gets back
    np.testing.assert_allclose(make_codec("delta").targets(chunk[None], state[None])[0, :, 7], chunk[:, 7])  # gripper absolute
    assert codec_from_checkpoint({}, "delta").name == "delta"  # a checkpoint from before codecs were recorded
    with pytest.raises(UserError, match="lego_min.experiments"):
        make_codec("joint-velocity")
