"""Helpers of ``build.py``: the target table, the zip checks, the test313 pytest plugin and
the scripts it runs in other interpreters (pip with markers, the install test in bpy)."""
