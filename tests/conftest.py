"""Fixtures several test modules share, and ``--shuffle SEED``: the files, and the tests of
each file, in a seeded random order (a test that passes only after another fails there)."""
import random

import pytest


def pytest_addoption(parser):
    parser.addoption("--shuffle", type=int, default=None, metavar="SEED",
                     help="run the files and each file's tests in a random order from SEED")


def pytest_collection_modifyitems(config, items):
    seed = config.getoption("--shuffle")
    if seed is None:
        return
    rng = random.Random(seed)
    by_file = {}
    for item in items:
        by_file.setdefault(str(item.path), []).append(item)
    files = list(by_file)
    rng.shuffle(files)
    items[:] = [item for f in files for item in rng.sample(by_file[f], len(by_file[f]))]


@pytest.fixture(scope="module")
def registered():
    """An empty scene with the add-on registered, for one test module."""
    import bpy

    import sketch2pose_addon as addon
    bpy.ops.wm.read_homefile(use_empty=True)
    addon.register()
    yield
    addon.unregister()
