"""Command line: pose SMPL-X from sketches, no Blender needed.

    python -m sketch2pose_addon.cli IMAGE [IMAGE ...] --out DIR [--keypoints FILE.json]
        [--mode reprojection] [--preview] [--no-contacts | --all-contacts] [--lambda-f X]
        [--quality fast|paper]
        [--depth JOINT=toward|away ...] [--facing toward|away|auto] [--swap arms|legs ...]
        [--touch HAND:PART ...] [--figures one|all]

Writes DIR/<stem>.json and DIR/<stem>.npz per image (``interfaces.md``); exits 0 when every
image produced a result, 1 when any failed (each failure: one line on stderr), 2 on bad usage.
``--figures all`` poses every human figure of a page in reading order as DIR/<stem>_<k>.json
and .npz (one figure found: the plain names), each drawing skipped named on stderr.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from .core.errors import InputError

PROG = "sketch2pose"


def add_fit_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options the command line and the batch share: the sketches, the output folder, the
    joints files and every option that changes the fit. An option added here is taken by both;
    ``fit_options`` turns them into the core's ``FitOptions``."""
    ap.add_argument("images", nargs="+", metavar="IMAGE", help="sketch image files")
    ap.add_argument("--out", required=True, metavar="DIR", help="output folder")
    ap.add_argument("--keypoints", action="append", metavar="FILE.json",
                    help="fit to these joints instead of running the keypoint network "
                         "(once for all images, or once per image in order)")
    ap.add_argument("--mode", choices=("sketch2pose", "reprojection"), default="sketch2pose",
                    help="reprojection: the plain L2 baseline of the paper")
    ap.add_argument("--no-contacts", action="store_true",
                    help="switch off the contact terms (and the push-out that keeps the hands "
                         "out of the body)")
    ap.add_argument("--all-contacts", action="store_true",
                    help="close every self-contact found in the drawing, also those the "
                         "network is not sure of (by default they are only suggested: "
                         "extras.contacts_suggested)")
    ap.add_argument("--lambda-f", type=float, default=10.0, help="foreshortening weight")
    ap.add_argument("--quality", choices=("fast", "paper"), default="fast",
                    help="fast: lifter start + pose prior, decimated contact mesh; paper: the "
                         "paper's way (EFT, full mesh, cubic foreshortening transform f)")
    ap.add_argument("--foreshortening", choices=("lifter", "paper"), default=None,
                    help="where the target bone foreshortening comes from: the learned lifter, "
                         "or the rough fit through the paper's cubic f (default: from --quality)")
    ap.add_argument("--depth", action="append", default=[], metavar="JOINT=toward|away",
                    help="keep the bone ending at JOINT (e.g. left_wrist = the left forearm, "
                         "left_knee = the thigh, neck = the torso) pointing toward or away "
                         "from the viewer; repeatable")
    ap.add_argument("--facing", choices=("toward", "away", "auto"), default=None,
                    help="whether the figure faces the viewer (default auto: the network's "
                         "facing; for a joints file, the one its left/right labels give)")
    ap.add_argument("--touch", action="append", default=[], metavar="HAND:PART",
                    help="close that hand onto that body part (e.g. left:pelvis, right:head, "
                         "left:right_wrist for hands together; the parts: "
                         "sketch2pose_addon.core.joint_names.TOUCH_PARTS); repeatable")
    ap.add_argument("--swap", action="append", default=[], choices=("arms", "legs"),
                    help="read the drawn arms (elbows, wrists) or legs (knees, ankles, toes) "
                         "with left and right exchanged, the torso as read: for a side view "
                         "whose near and far limbs came out the wrong way round; repeatable")
    ap.add_argument("--figures", choices=("one", "all"), default="one",
                    help="one: the drawing is one figure (default); all: pose every human "
                         "figure of the page (a sheet of thumbnails) in reading order, rows top "
                         "to bottom then left to right, as <stem>_1, <stem>_2, ...; drawings "
                         "that are not a human figure are skipped and named")
    ap.add_argument("--threads", type=int, default=2, help="CPU threads (default 2)")
    return ap


def parse_touches(items) -> tuple:
    """``--touch left:pelvis`` items -> ``FitOptions.touches`` (InputError when wrong)."""
    from .core.readings import check_touches
    pairs = []
    for item in items or ():
        hand, sep, part = str(item).partition(":")
        if not sep:
            raise InputError(f"--touch {item!r}: give HAND:PART, e.g. left:pelvis")
        pairs.append((hand.strip(), part.strip()))
    return check_touches(pairs)


def check_fit_arguments(ap: argparse.ArgumentParser, args) -> None:
    """Usage errors in the shared options (``ap.error``: exit status 2)."""
    if args.keypoints and len(args.keypoints) not in (1, len(args.images)):
        ap.error(f"give --keypoints once, or once per image ({len(args.images)} images, "
                 f"{len(args.keypoints)} joints files)")
    if not math.isfinite(args.lambda_f) or args.lambda_f < 0:
        ap.error("--lambda-f must be a non-negative number")
    if args.threads < 1:
        ap.error("--threads must be at least 1")
    if getattr(args, "figures", "one") == "all" and args.keypoints:
        ap.error("--figures all reads every figure from the drawing; a joints file "
                 "(--keypoints) holds one figure: leave one of them out")
    from .core.readings import parse_depth
    try:
        parse_depth(args.depth)
        parse_touches(getattr(args, "touch", None))
    except InputError as exc:
        ap.error(str(exc))


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m sketch2pose_addon.cli",
                                 description="Estimate a 3D SMPL-X pose from character sketches.")
    add_fit_arguments(ap)
    ap.add_argument("--preview", action="store_true",
                    help="also write DIR/<stem>_preview.png (fit over sketch, body front/side)")
    return ap


def parse_args(argv=None):
    ap = build_parser()
    args = ap.parse_args(argv)
    check_fit_arguments(ap, args)
    return args


def fit_options(args, body_path=None):
    """The core's FitOptions for the shared options of ``add_fit_arguments``."""
    from .core.readings import parse_depth
    from .core.options import FitOptions
    every_contact = {"contact_sure": 0.0} if getattr(args, "all_contacts", False) else {}
    return FitOptions(mode=args.mode, lambda_f=args.lambda_f, use_contacts=not args.no_contacts,
                      **every_contact, quality=args.quality, foreshortening=args.foreshortening,
                      body_path=body_path, depth=parse_depth(getattr(args, "depth", None)),
                      facing=getattr(args, "facing", None) or "auto",
                      touches=parse_touches(getattr(args, "touch", None)),
                      swap=tuple(getattr(args, "swap", None) or ()))


def with_file_choices(options, kp_file, args=None):
    """``options`` with the depth and facing choices a result JSON used as the joints file
    recorded (``extras.depth``, ``extras.facing``) and its touches (contacts with ``touch``),
    so it fits again the way it was fitted; ``--depth`` / ``--facing`` on the command line win,
    ``--touch`` adds to the file's."""
    import dataclasses
    from .core.readings import check_touches, choices_from_json
    if not kp_file:
        return options
    try:
        d = json.loads(Path(kp_file).read_text())
        depth, facing = choices_from_json(d)
        touches = check_touches([tuple(c["touch"]) for c in d.get("contacts") or ()
                                 if isinstance(c, dict) and c.get("touch")])
    except (OSError, ValueError, TypeError, AttributeError, InputError):
        return options          # the joints reader reports what is wrong with the file
    given = args is None or getattr(args, "facing", None) is not None
    return dataclasses.replace(options, depth={**depth, **options.depth},
                               facing=options.facing if given or facing is None else facing,
                               touches=check_touches(list(touches) + list(options.touches)))


def joints_file_of(args, i: int) -> str | None:
    """The joints file for the i-th image (None: the networks read the sketch)."""
    if not args.keypoints:
        return None
    return args.keypoints[0] if len(args.keypoints) == 1 else args.keypoints[i]


def output_stems(images) -> list[str]:
    """One output name per image: its file stem, with ``_`` appended while it is taken (two
    ``char1.png`` from different folders write ``char1`` and ``char1_``)."""
    stems, taken = [], set()
    for image in images:
        stem = Path(image).stem
        while stem in taken:
            stem += "_"
        taken.add(stem)
        stems.append(stem)
    return stems


def figure_stems(stem: str, n: int) -> list[str]:
    """Output names of the n figures of one page: ``<stem>_1`` ... (one figure: ``<stem>``)."""
    return [stem] if n == 1 else [f"{stem}_{k}" for k in range(1, n + 1)]


def run_sheet(image_path: str, out_dir: Path, options, preview: bool, stem: str,
              warn=None) -> list[Path]:
    """Every human figure of a page posed and written (``--figures all``); each drawing
    skipped is passed to ``warn`` as one line. Returns the JSON paths, reading order."""
    from .core import figures, pipeline
    from .core.image_io import load_image
    from .core.sheet import pose_figures
    image = load_image(image_path)
    sheet = pose_figures(image_path, options, image=image)
    for skip in sheet.skipped:
        (warn or print)(skip.message(Path(image_path).name))
    paths = []
    for result, name in zip(sheet.results, figure_stems(stem, len(sheet.results))):
        json_path, _ = result.write(out_dir, name)
        if preview:
            from .core.preview import write_preview
            write_preview(result, out_dir / f"{name}_preview.png", image=image,
                          body=pipeline.get_body(options.body_path))
        paths.append(json_path)
    if preview:
        figures.write_sheet_picture(out_dir / f"{stem}_figures.png", image, sheet)
    return paths


def run_one(image_path: str, kp_file: str | None, out_dir: Path, options, preview: bool,
            stem: str, args=None):
    from .core import pipeline
    from .core.corrections import fit_then_swap
    from .core.image_io import load_image
    from .core.joints_file import joints_for_image
    if kp_file is None:
        result = fit_then_swap(lambda o, p: pipeline.pose_from_image(image_path, o, p), options)
        image = load_image(image_path) if preview else None
    else:
        t0 = time.perf_counter()
        image = load_image(image_path)
        h, w = image.shape[:2]
        kp = joints_for_image(kp_file, (w, h))
        options = with_file_choices(options, kp_file, args)
        t_load = time.perf_counter() - t0

        def fit(o, p):
            r = pipeline.pose_from_keypoints(kp, (w, h), o, progress=p, image_path=image_path,
                                             timings={"load": t_load, "keypoints": 0.0})
            r.timings_s["total"] = time.perf_counter() - t0
            return r
        result = fit_then_swap(fit, options)
    json_path, _ = result.write(out_dir, stem)
    if preview:
        from .core.preview import write_preview
        write_preview(result, out_dir / f"{stem}_preview.png", image=image,
                      body=pipeline.get_body(options.body_path))
    return json_path


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch
    torch.set_num_threads(args.threads)
    options = fit_options(args)
    out_dir = Path(args.out)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"{PROG}: cannot create the output folder {out_dir}: {exc.strerror}",
              file=sys.stderr)
        return 1
    failures = 0
    for i, (image, stem) in enumerate(zip(args.images, output_stems(args.images))):
        try:
            if args.figures == "all":
                paths = run_sheet(image, out_dir, options, args.preview, stem,
                                  warn=lambda line: print(f"{PROG}: {line}", file=sys.stderr))
            else:
                paths = [run_one(image, joints_file_of(args, i), out_dir, options,
                                 args.preview, stem, args)]
            for k, path in enumerate(paths, 1):
                label = f"{image} (figure {k})" if len(paths) > 1 else f"{image}"
                print(f"{label}: wrote {path}")
                for note in (facing_note(path), suggestions_note(path), sheet_note(path)):
                    if note:
                        print(f"{label}: {note}")
        except InputError as exc:
            failures += 1
            msg = _one_line(exc)
            named = str(image) in msg or Path(image).name in msg
            print(f"{PROG}: {msg}" if named else f"{PROG}: {image}: {msg}", file=sys.stderr)
        except Exception as exc:  # keep going: one image's failure must not stop the rest
            failures += 1
            print(f"{PROG}: {image}: failed ({type(exc).__name__}: {_one_line(exc)})",
                  file=sys.stderr)
    return 0 if failures == 0 else 1


def facing_note(json_path) -> str:
    """A line for a result whose facing the network was unsure of (``extras.facing.unsure``)."""
    facing = (json.loads(Path(json_path).read_text()).get("extras") or {}).get("facing") or {}
    if not facing.get("unsure"):
        return ""
    other = "away" if facing.get("value") == "toward" else "toward"
    return (f"facing unsure ({100 * float(facing.get('confidence') or 0.5):.0f} %, read as "
            f"{facing.get('value')}): if the figure faces {other}, run again with "
            f"--facing {other}")


def sheet_note(json_path) -> str:
    """A line for a page posed as one figure that holds several (``extras.figures_on_page``)."""
    n = (json.loads(Path(json_path).read_text()).get("extras") or {}).get("figures_on_page")
    if not n:
        return ""
    return (f"the page holds {n} human figures and only one was posed: --figures all poses "
            f"each of them")


def suggestions_note(json_path) -> str:
    """A line for a result with contacts found but not closed (``extras.contacts_suggested``)."""
    from .core.preview import suggestion_label
    from .core.result import contact_from_json
    extras = json.loads(Path(json_path).read_text()).get("extras") or {}
    found = [contact_from_json(c) for c in extras.get("contacts_suggested") or []]
    if not found:
        return ""
    return (f"{len(found)} contact(s) not sure enough to close ("
            + ", ".join(suggestion_label(c) for c in found)
            + "): --all-contacts closes them, --touch HAND:PART puts one hand on a part")


def _one_line(exc) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
