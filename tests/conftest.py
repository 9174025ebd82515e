"""Fixtures several test modules share."""
import pytest


@pytest.fixture(scope="module")
def registered():
    """An empty scene with the add-on registered, for one test module."""
    import bpy

    import sketch2pose_addon as addon
    bpy.ops.wm.read_homefile(use_empty=True)
    addon.register()
    yield
    addon.unregister()
