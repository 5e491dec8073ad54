"""The runnable examples in the env and experiment docstrings run and print what they say."""

import doctest

import pytest

import torchrl_teleop.envs.free_floating
import torchrl_teleop.envs.gym
import torchrl_teleop.configs
import torchrl_teleop.envs
import torchrl_teleop.envs._obstacles
import torchrl_teleop.experiment
import torchrl_teleop.gym_wrappers
import torchrl_teleop.pretrained


@pytest.mark.parametrize("module", [
    torchrl_teleop.configs,
    torchrl_teleop.envs,
    torchrl_teleop.envs._obstacles,
    torchrl_teleop.envs.free_floating,
    torchrl_teleop.envs.gym,
    torchrl_teleop.experiment,
    torchrl_teleop.gym_wrappers,
    torchrl_teleop.pretrained,
], ids=lambda m: m.__name__)
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0
    assert result.failed == 0
