"""The runnable examples in the docstrings of every module of the package run
and print what they say (the CI's doctest run: ``pytest tests/docs/test_docstring_examples.py``)."""

import doctest
import importlib
import pkgutil

import pytest

import torchrl_teleop

MODULES = sorted(
    info.name for info in pkgutil.walk_packages(torchrl_teleop.__path__, prefix="torchrl_teleop.")
)
# Modules whose docstrings carry examples: a module that loses all of them fails.
WITH_EXAMPLES = {
    "torchrl_teleop.trainers.components",
    "torchrl_teleop.modules.controllers",
    "torchrl_teleop.envs",
    "torchrl_teleop.envs._obstacles",
    "torchrl_teleop.envs.wrappers",
    "torchrl_teleop.policies.pretrained",
    "torchrl_teleop._checks",
    "torchrl_teleop._compat",
    "torchrl_teleop.algorithms",
    "torchrl_teleop.scenarios",
    "torchrl_teleop.envs.faults",
    "torchrl_teleop.envs.free_floating",
    "torchrl_teleop.envs.gym",
    "torchrl_teleop.link",
    "torchrl_teleop.link._net",
    "torchrl_teleop.link.agent",
    "torchrl_teleop.link.inprocess",
    "torchrl_teleop.link.launcher",
    "torchrl_teleop.link.model",
    "torchrl_teleop.link.packets",
    "torchrl_teleop.link.relay",
    "torchrl_teleop.link.robot",
    "torchrl_teleop.objectives.adsac",
    "torchrl_teleop.objectives.bsac",
    "torchrl_teleop.objectives.inner_sac",
    "torchrl_teleop.objectives.keyed",
    "torchrl_teleop.objectives.vdpo",
    "torchrl_teleop.objectives.updater",
    "torchrl_teleop.transforms",
    "torchrl_teleop.transforms._jitter",
    "torchrl_teleop.transforms._link",
    "torchrl_teleop.transforms._state",
    "torchrl_teleop.transforms.action_delay",
    "torchrl_teleop.transforms.augment_state",
    "torchrl_teleop.transforms.faults",
    "torchrl_teleop.transforms.fault_suite",
    "torchrl_teleop.evaluation",
    "torchrl_teleop.transforms.observation_delay",
    "torchrl_teleop._moved",
    "torchrl_teleop.modules",
    "torchrl_teleop.modules.networks",
    "torchrl_teleop.files",
    "torchrl_teleop.trainers",
    "torchrl_teleop.trainers.builders",
    "torchrl_teleop.trainers.checkpoint",
    "torchrl_teleop.trainers.config",
    "torchrl_teleop.trainers.hooks",
    "torchrl_teleop.trainers.loggers",
    "torchrl_teleop.trainers.memory",
    "torchrl_teleop.trainers.run_folder",
    "torchrl_teleop.trainers.trainer",
}


def test_every_module_is_walked():
    assert set(WITH_EXAMPLES) <= set(MODULES)
    assert "torchrl_teleop.transforms._channel" in MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0, name
    if name in WITH_EXAMPLES:
        assert result.attempted > 0, name


#: The scripts under recipes/ whose docstrings carry examples.
RECIPE_MODULES = ("passive_policies",)


@pytest.mark.parametrize("name", RECIPE_MODULES)
def test_recipe_module_examples(name):
    from _recipes import load_recipe

    module = load_recipe(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.failed == 0 and result.attempted > 0, name
