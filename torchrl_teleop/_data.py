"""Where the package's data folders are: the MJCF worlds (``envs/`` of a checkout,
``torchrl_teleop._mjcf`` in the wheel) and the shipped policies (``results/`` of a
checkout, ``torchrl_teleop._results`` in the wheel). pyproject.toml maps each
top-level folder onto its data package, so the package resource is the one
answer in a wheel and in an editable install; a checkout used through
``PYTHONPATH`` alone has no data package, and its folder beside the package is
read. Imports no torch (``gym.make`` of the env stays light).

    >>> from torchrl_teleop._data import data_dir
    >>> (data_dir("torchrl_teleop._mjcf", "envs", "free_floating.xml") / "free_floating.xml").is_file()
    True
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["data_dir"]


def data_dir(package: str, checkout_folder: str, probe: str) -> Path | None:
    """The folder of data package ``package`` that holds ``probe`` (a file name or a
    glob), else ``<checkout>/<checkout_folder>`` if it holds it, else None."""
    try:
        # str() of a namespace package's MultiplexedPath is not a path: ask for a file in it.
        path = Path(str(resources.files(package).joinpath("__probe__"))).parent
        if any(path.glob(probe)):
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    path = Path(__file__).resolve().parents[1] / checkout_folder
    return path if path.is_dir() and any(path.glob(probe)) else None
