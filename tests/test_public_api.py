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
