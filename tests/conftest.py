import os
import sys
from pathlib import Path

# Headless rendering for the render tests (Mesa llvmpipe through EGL works without a display).
os.environ.setdefault("MUJOCO_GL", "egl")

# The tests live in folders by subject (transforms/, objectives/, envs/, policies/, configs/, recipes/,
# link/, docs/, newcomer/, reliability/), without __init__.py: pytest's default "prepend" import mode
# puts each test file's folder on sys.path, so a folder's own helpers (transforms/_delay_utils.py,
# transforms/_transform_base.py) and sibling test modules import by their bare names, and every
# test file's basename must stay unique across folders. The helpers shared by all folders
# (_recipes.py) live here, at tests/, which is put on sys.path for every folder and import mode.
_TESTS = str(Path(__file__).resolve().parent)
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)


# The longest tests first (marked slow, then the folders that train or spawn processes): with
# pytest-xdist both workers start on them, and the short ones fill the end, so that neither
# worker idles while the other finishes a long test. Within a group the order is unchanged.
_HEAVY = ("recipes", "reliability", "newcomer", "link", "docs")


def pytest_collection_modifyitems(config, items):
    def group(item):
        folder = Path(str(item.fspath)).parent.name
        return 0 if item.get_closest_marker("slow") else 1 if folder in _HEAVY else 2

    items.sort(key=group)
