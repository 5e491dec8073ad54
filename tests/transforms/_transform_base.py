"""The matrix every transform of ``torchrl_teleop.transforms`` is tested on, written once.

After torchrl's ``test/transforms/_transforms_common.py`` (``TransformBase``): a test class of
a transform subclasses :class:`TransformBase`, says which transform (and base env) each env
layout runs, and gets the five layout checks from here:

=====================================  ==============================================
``test_single_trans_env_check``        ``TransformedEnv(env, t)``
``test_serial_trans_env_check``        ``SerialEnv(2, lambda: TransformedEnv(env, t))``
``test_parallel_trans_env_check``      ``ParallelEnv(2, lambda: TransformedEnv(env, t))``
``test_trans_serial_env_check``        ``TransformedEnv(SerialEnv(2, env), t)``
``test_trans_parallel_env_check``      ``TransformedEnv(ParallelEnv(2, env), t)``
=====================================  ==============================================

Each one runs ``check_env_specs``, then a rollout of ``ROLLOUT[layout]`` steps whose batch
shape it checks, then the class's ``check_<layout>(env, td)`` with what that transform must
show on that rollout (the default checks nothing more). The ParallelEnv is closed whatever
happens. Its workers start with ``fork`` where the platform has it (``MP_START``); the
factories are pickled all the same, so that what ``spawn`` needs (macOS, Windows) is checked.

The six other tests of torchrl's matrix (``REQUIRED``: no env, Compose, env, nn.Module, replay
buffer, inverse) say something different for every transform, so each class writes its own:
a class that leaves one out is refused when its module is imported (a collection error, not
a test that silently goes missing).
"""

from __future__ import annotations

import functools
import multiprocessing
import pickle
from dataclasses import dataclass
from typing import Callable

import pytest
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, Transform, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

LAYOUTS = ("single", "serial", "parallel", "trans_serial", "trans_parallel")
#: the matrix tests each class writes itself
REQUIRED = ("test_transform_no_env", "test_transform_compose", "test_transform_env", "test_transform_model",
            "test_transform_rb", "test_transform_inverse")
N_ENVS = 2
#: The ParallelEnv workers' start method: "fork" where the platform has it (a forked worker
#: does not import torch again, about 1 s against 5-10 s for "spawn"); the factories stay
#: picklable, so "spawn" (the only one on macOS / Windows) runs the same tests.
MP_START = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"


def mock_env() -> EnvBase:
    return ContinuousActionVecMockEnv()


def _transformed(env_factory, transform_factory) -> TransformedEnv:
    return TransformedEnv(env_factory(), transform_factory())


def transformed(env_factory, transform_factory) -> Callable[[], TransformedEnv]:
    """A picklable factory of ``TransformedEnv(env_factory(), transform_factory())`` (ParallelEnv
    spawns its workers: both factories must be module-level functions or partials of them)."""
    return functools.partial(_transformed, env_factory, transform_factory)


@dataclass(frozen=True)
class Case:
    """What one layout runs: zero-argument factories of the transform and of the (one) base env,
    and the test id when a layout runs several cases."""

    transform: Callable[[], Transform]
    env: Callable[[], EnvBase] = mock_env
    id: str | None = None


class TransformBase:
    """The layout checks of one transform (or one family of transforms).

    A subclass sets ``CASES``: for each layout of ``LAYOUTS``, one :class:`Case` (one test) or
    a list of them (one test each, by ``Case.id``); ``ROLLOUT`` overrides the rollout lengths;
    ``check_<layout>(env, td)`` adds what the transform must show on that rollout.
    """

    CASES: dict[str, Case | list[Case]] = {}
    ROLLOUT: dict[str, int] = {}
    _ROLLOUT_DEFAULT = 4

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        missing_layouts = [layout for layout in LAYOUTS if layout not in cls.CASES]
        missing_tests = [name for name in REQUIRED if not callable(getattr(cls, name, None))]
        if missing_layouts or missing_tests:
            raise TypeError(f"{cls.__name__} (a TransformBase) must set CASES for the layouts {missing_layouts} "
                            f"and write {missing_tests}")
        unknown = set(cls.CASES) - set(LAYOUTS)
        if unknown:
            raise TypeError(f"{cls.__name__}.CASES names unknown layouts {sorted(unknown)}; they are {LAYOUTS}")

    # ------------------------------------------------------------ parametrisation
    def pytest_generate_tests(self, metafunc):
        """A layout given a list of cases runs one test per case (ids from ``Case.id``)."""
        layout = _layout_of(metafunc.function.__name__)
        if layout is None or "case" not in metafunc.fixturenames:
            return
        cases = self.CASES[layout]
        if isinstance(cases, list):
            metafunc.parametrize("case", cases, ids=[c.id for c in cases])

    @pytest.fixture
    def case(self, request) -> Case:
        """The one case of a layout given a single :class:`Case` (a list parametrises instead)."""
        return self.CASES[_layout_of(request.function.__name__)]

    # ------------------------------------------------------------ the checks
    def _check(self, layout: str, env: EnvBase) -> None:
        check_env_specs(env)
        steps = self.ROLLOUT.get(layout, self._ROLLOUT_DEFAULT)
        td = env.rollout(steps)
        assert td.shape == (*env.batch_size, steps), (layout, td.shape)
        getattr(self, f"check_{layout}")(env, td)

    def test_single_trans_env_check(self, case):
        self._check("single", TransformedEnv(case.env(), case.transform()))

    def test_serial_trans_env_check(self, case):
        self._check("serial", SerialEnv(N_ENVS, transformed(case.env, case.transform)))

    def test_parallel_trans_env_check(self, case):
        factory = transformed(case.env, case.transform)
        pickle.loads(pickle.dumps(factory))  # spawn pickles it
        env = ParallelEnv(N_ENVS, factory, mp_start_method=MP_START)
        try:
            self._check("parallel", env)
        finally:
            env.close()

    def test_trans_serial_env_check(self, case):
        self._check("trans_serial", TransformedEnv(SerialEnv(N_ENVS, case.env), case.transform()))

    def test_trans_parallel_env_check(self, case):
        pickle.loads(pickle.dumps(case.env))  # spawn pickles it
        env = TransformedEnv(ParallelEnv(N_ENVS, case.env, mp_start_method=MP_START), case.transform())
        try:
            self._check("trans_parallel", env)
        finally:
            env.close()

    # ------------------------------------------------------------ what each transform adds
    def check_single(self, env, td):
        pass

    def check_serial(self, env, td):
        pass

    def check_parallel(self, env, td):
        pass

    def check_trans_serial(self, env, td):
        pass

    def check_trans_parallel(self, env, td):
        pass


def _layout_of(test_name: str) -> str | None:
    return _LAYOUT_OF_TEST.get(test_name)


_LAYOUT_OF_TEST = {
    "test_single_trans_env_check": "single",
    "test_serial_trans_env_check": "serial",
    "test_parallel_trans_env_check": "parallel",
    "test_trans_serial_env_check": "trans_serial",
    "test_trans_parallel_env_check": "trans_parallel",
}
