"""The pytest plugin of ``build.py test313`` (``-p torch_probe``).

Records each test's outcome in the file ``$S2P_TEST313_LOG``, and whether it failed (or was
skipped) only because torch is missing -- in the test process or in a process whose result the
test was handed (a fixture's ``subprocess.CompletedProcess``). Such a failure is reported to
pytest as a skip that says so; any other failure stays a failure.
"""
import os, subprocess
import pytest
MARKS = ("No module named 'torch'", "No module named \\'torch\\'",
         "could not import 'torch'",
         "PyTorch is not installed for Blender")   # the add-on's own advice (preferences)
REASON = "needs torch, which .venv313 (Python 3.13) does not have"
def _texts(obj, depth=0):
    if isinstance(obj, subprocess.CompletedProcess):
        yield f"{obj.stdout}{obj.stderr}"
    elif isinstance(obj, (tuple, list)) and depth < 3:
        for o in obj:
            yield from _texts(o, depth + 1)
def _log(kind, nodeid):
    with open(os.environ["S2P_TEST313_LOG"], "a") as f:
        f.write(f"{kind} {nodeid}\n")
def _kind(text):
    return "torch" if any(m in text for m in MARKS) else "failed"
def _as_skip(rep, path, lineno):
    rep.outcome = "skipped"
    rep.longrepr = (str(path), lineno, f"Skipped: {REASON}")
@pytest.hookimpl(hookwrapper=True)    # the report as made: before anything counts it
def pytest_make_collect_report(collector):
    report = (yield).get_result()
    if report.failed or report.skipped:
        kind = _kind(str(report.longrepr))
        _log(kind, report.nodeid)
        if kind == "torch" and report.failed:
            _as_skip(report, report.nodeid, 0)
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    rep = (yield).get_result()
    if rep.failed or rep.skipped:
        text = str(rep.longrepr) + "".join(
            t for v in getattr(item, "funcargs", {}).values() for t in _texts(v))
        kind = _kind(text)
        _log(kind, item.nodeid)
        if kind == "torch" and rep.failed:
            _as_skip(rep, item.location[0], (item.location[1] or 0) + 1)
    elif rep.when == "call":
        _log("passed", item.nodeid)
