"""The fit's settings: ``FitOptions``, the one object that reaches the optimizer, and the
quality presets it takes its defaults from.

A field left out takes its default once, when the options are made (``__post_init__``): the
iteration counts, EFT and the foreshortening source from the ``quality`` preset, the contact
threshold from ``contacts.SURE``. After that every field holds the value the fit uses.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .contacts import SURE
from .errors import InputError
from .readings import FACING_VALUES, check_depth, check_pins, check_swap, check_touches

WARM_ROUGH_ITERATIONS = 40   # re-fitting edited joints from the current pose
REPROJECTION_ITERATIONS = 210

# Per quality level. "paper": the paper's way — EFT (the lifter's weights optimised, 150 rough
# + 60 final iterations), the full mesh skinned for the contact terms. "fast": the lifter's
# prediction starts a direct pose optimisation under the learned prior (90 rough + 60 final
# iterations: on 60 validation drawings 90 rough iterations end within 0.02 deg of 150 from
# the exact joints and 0.1 deg end to end, 0.55 s sooner; 60 moved 3 of them by over 5 deg),
# contact terms on the decimated contact mesh, foreshortening targets from the lifter.
# "paper" also takes its foreshortening targets through the paper's cubic f (Sec. 4.4).
# --mode reprojection (Eq. 1 alone) runs the rough fit for REPROJECTION_ITERATIONS.
# Costs and accuracy of both: tests/bench/README.md.
QUALITY = {
    "fast": {"rough_iterations": 90, "final_iterations": 60, "fast_mesh": True, "eft": False,
             "foreshortening": "lifter"},
    "paper": {"rough_iterations": 150, "final_iterations": 60, "fast_mesh": False, "eft": True,
              "foreshortening": "paper"},
}
MODES = ("sketch2pose", "reprojection")


@dataclass
class FitOptions:
    mode: str = "sketch2pose"             # "sketch2pose" (Eq. 4) | "reprojection" (Eq. 1 only)
    lambda_f: float = 10.0
    # Expected joint-placement error, x the figure's size (bounding-box diagonal): E_parallel
    # trusts short bones less and turns robust (final_fit.noise_terms). 0, for given joints and
    # the keypoint network's alike: the weights were made for the first network's joints (6 %,
    # synthetic noise of 3 % of the figure with 5 % outliers: tests/bench/README.md, "noisy");
    # the version-2 network places its joints closer (median 1.9 % on held-out mesh drawings),
    # and end to end the weights cost accuracy: validation drawings 31.7 deg with 0.06, 31.1
    # with 0.015, 30.9 with the robust loss alone, 30.4 with neither; held out 24.3 -> 23.4
    # deg (paired -0.92 +- 0.20; tests/bench/bench_end_to_end.py, models/README.md).
    keypoint_noise: float = 0.0
    use_contacts: bool = True
    # a found contact is closed when the heatmap's peak in it reaches this, else only
    # suggested; 0: every found contact is closed
    contact_sure: float = SURE
    quality: str = "fast"                 # "fast" | "paper": the defaults of the next four
    rough_iterations: int | None = None   # default: the quality's (a warm start's: WARM_...)
    final_iterations: int | None = None   # default: the quality's
    eft: bool | None = None               # fine-tune the lifter's weights; default: quality's
    # target bone-screen angles: "lifter" (the learned lifter's prediction, trained on
    # distorted proportions; needs the lifter) or "paper" (the rough fit's angles through the
    # paper's normalisation and cubic f, Sec. 4.4); default: the quality's
    foreshortening: str | None = None
    body_path: str | None = None          # None: the free body; or a user's SMPLX_NEUTRAL.npz
    use_parallel: bool = True
    use_foreshortening: bool = True
    use_regularity: bool = True
    use_naturalness: bool = True
    use_lifter: bool = True               # start from / fine-tune the learned 2D->3D lifter
    # The artist's corrections (readings.py, corrections.py). depth: keypoint a bone ends at ->
    # "toward" | "away" (in the fitted labelling); facing: None (the joints' labels as given),
    # "toward", "away" or "auto" (the network's facing when it has one, else the labels');
    # facing_prob: the network's probability that the figure faces the viewer (None: the
    # network gave none); pins: SMPL-X body joint -> local axis-angle kept as is; warm_start:
    # start from this pose ({"global_orient", "body_pose", "camera": (metres per pixel, (tx,
    # ty)), optional "keep_depth": depth signs held like ``depth`` but not recorded}) instead
    # of the lifter's (rough_iterations then default to WARM_ROUGH_ITERATIONS; 0: the final
    # fit only)
    depth: dict = field(default_factory=dict)
    facing: str | None = None
    facing_prob: float | None = None
    pins: dict = field(default_factory=dict)
    warm_start: dict | None = None
    # the artist's own contacts: (hand "left" | "right", body part) pairs, the hand closed onto
    # the part (corrections.add_contact; joint_names.TOUCH_PARTS names the parts)
    touches: tuple = ()
    # the drawn limbs to read with left and right exchanged ("arms", "legs"): the fit as
    # usual, then ``corrections.swap_sides`` on it (``corrections.fit_then_swap``, as the
    # panel's Swap Arms / Swap Legs do); the pipeline itself fits the joints as labelled
    swap: tuple = ()

    def __post_init__(self):
        preset = QUALITY.get(self.quality, QUALITY["fast"])    # an unknown one: check() says
        if self.contact_sure is None:
            self.contact_sure = SURE
        if self.keypoint_noise is None:
            self.keypoint_noise = 0.0
        if self.final_iterations is None:
            self.final_iterations = preset["final_iterations"]
        if self.rough_iterations is None:
            if self.warm_start is not None:
                self.rough_iterations = WARM_ROUGH_ITERATIONS
            elif self.mode == "reprojection":   # the rough fit is the whole fit (below)
                self.rough_iterations = REPROJECTION_ITERATIONS - self.final_iterations
            else:
                self.rough_iterations = preset["rough_iterations"]
        if self.eft is None:
            self.eft = preset["eft"]
        if self.foreshortening is None:
            self.foreshortening = preset["foreshortening"]

    def check(self) -> "FitOptions":
        if self.mode not in MODES:
            raise InputError(f"unknown mode {self.mode!r} (use 'sketch2pose' or 'reprojection')")
        if self.foreshortening not in ("lifter", "paper"):
            raise InputError(f"unknown foreshortening {self.foreshortening!r} "
                             "(use 'lifter' or 'paper')")
        if self.quality not in QUALITY:
            raise InputError(f"unknown quality {self.quality!r} (use 'fast' or 'paper')")
        if not np.isfinite(self.lambda_f) or self.lambda_f < 0:
            raise InputError(f"lambda_f must be a non-negative number, not {self.lambda_f}")
        if self.facing not in (None,) + FACING_VALUES:
            raise InputError(f"unknown facing {self.facing!r} (use 'toward', 'away' or 'auto')")
        self.depth = check_depth(self.depth)
        self.pins = check_pins(self.pins)
        self.touches = check_touches(self.touches)
        self.swap = check_swap(self.swap)
        return self

    @property
    def fast_mesh(self) -> bool:
        """The contact terms on the decimated contact mesh (else the full mesh is skinned)."""
        return QUALITY[self.quality]["fast_mesh"]

    def iterations(self) -> tuple[int, int]:
        """(rough, final) iteration counts; in reprojection mode (Eq. 1 alone) the rough fit
        is the whole fit and runs both."""
        r, f = int(self.rough_iterations), int(self.final_iterations)
        return (r + f, f) if self.mode == "reprojection" else (r, f)
