"""The optimisation loop both fits run (rough fit, final fit): Adam steps on an energy, with
the cancel check and the progress report between iterations."""
from __future__ import annotations

from .errors import Cancelled

PROGRESS_EVERY = 10          # iterations between two progress reports


def minimise(opt, energy, iterations: int, stage: str, progress=None, cancel=None) -> None:
    """Run ``iterations`` steps of the optimizer ``opt`` on ``energy() -> (B,)`` tensor (summed
    over the batch of starts), or None: nothing to optimise, the loop stops. Raises
    ``errors.Cancelled`` when ``cancel`` (``.is_set()``) is set before an iteration; reports
    ``progress(stage, fraction)`` every ``PROGRESS_EVERY`` iterations."""
    for it in range(iterations):
        if cancel is not None and cancel.is_set():
            raise Cancelled()
        opt.zero_grad()
        e = energy()
        if e is None:
            break
        e.sum().backward()
        opt.step()
        if progress is not None and it % PROGRESS_EVERY == 0:
            progress(stage, it / iterations)
