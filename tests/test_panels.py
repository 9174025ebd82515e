"""The sidebar's draw code against the Blender under test (no torch: it runs in every one).

Blender builds a ``UILayout`` only while a window draws, so a panel's draw is run here on a
checking layout (``panel_check.CheckingLayout``) that looks up every name the draw code uses in
this Blender's RNA. ``test_addon.py`` draws every panel of a posed scene the same way, and the
install test of ``build.py`` in the installed extension (bpy 4.2, 5.0.1, 5.2.3).
``registered``: tests/conftest.py.
"""
from panel_check import draw_panels


def test_the_panel_draws_with_names_this_blender_knows(registered):
    """The sidebar as the artist first sees it (no torch needed: every Blender under test)."""
    from sketch2pose_addon import ui
    drawn = draw_panels(ui)
    assert "SKETCH2POSE_PT_main" in drawn
    assert ("operator", "sketch2pose.pose_from_sketch", None) in drawn["SKETCH2POSE_PT_main"]
