"""Old module paths that still import, with a DeprecationWarning naming the new one.

``import torchrl_teleop.configs`` gives :mod:`torchrl_teleop.trainers.components` (the same
module object), ``torchrl_teleop.controllers`` gives :mod:`torchrl_teleop.modules.controllers`,
and so on (:data:`MOVED`); ``torchrl_teleop.experiment``, which gathered names of several
modules, gives a module that finds each name in its own module (:data:`SPLIT`).

Example:
    >>> import warnings
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     from torchrl_teleop.controllers import NominalForecast
    >>> NominalForecast.__module__, caught[0].category.__name__
    ('torchrl_teleop.modules.controllers', 'DeprecationWarning')
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

#: old module -> the module it became.
MOVED = {
    "torchrl_teleop.configs": "torchrl_teleop.trainers.components",
    "torchrl_teleop.controllers": "torchrl_teleop.modules.controllers",
    "torchrl_teleop.gym_wrappers": "torchrl_teleop.envs.wrappers",
    "torchrl_teleop.pretrained": "torchrl_teleop.policies.pretrained",
}
#: old modules that gathered names of others -> {name: the module that owns it}.
SPLIT = {
    "torchrl_teleop.experiment": {
        **dict.fromkeys(("ALGORITHMS", "INITIAL_COMMANDS", "POLICY_KEY", "DelayConfig", "check_algorithm",
                         "delay_transforms", "make_env"), "torchrl_teleop.env_factory"),
        **dict.fromkeys(("evaluate", "run_episodes", "summarize"), "torchrl_teleop.evaluation"),
        **dict.fromkeys(("atomic_torch_save", "atomic_write_bytes", "atomic_write_json", "figure_png", "labelled_file"),
                        "torchrl_teleop.files"),
        **dict.fromkeys(("check_policy_covers", "load_policy", "policy_history", "save_policy"),
                        "torchrl_teleop.policies"),
    },
}


def _warn(old: str, new: str) -> None:
    warnings.warn(f"{old} is deprecated: import from {new} instead", DeprecationWarning, stacklevel=3)


class _SplitModule(types.ModuleType):
    def __getattr__(self, name):
        owners = SPLIT[self.__name__]
        if name not in owners:
            raise AttributeError(f"module {self.__name__!r} has no attribute {name!r}")
        _warn(f"{self.__name__}.{name}", owners[name])
        return getattr(importlib.import_module(owners[name]), name)

    def __dir__(self):
        return sorted(SPLIT[self.__name__])


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, name, path=None, target=None):
        if name in MOVED or name in SPLIT:
            return importlib.util.spec_from_loader(name, self)
        return None

    def create_module(self, spec):
        if spec.name in MOVED:
            _warn(spec.name, MOVED[spec.name])
            return importlib.import_module(MOVED[spec.name])
        module = _SplitModule(spec.name, f"Deprecated: its names live in {sorted(set(SPLIT[spec.name].values()))}.")
        module.__all__ = sorted(SPLIT[spec.name])
        return module

    def exec_module(self, module):
        pass


def install() -> None:
    """Makes the old paths importable (idempotent)."""
    if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(_MovedFinder())
