"""Pose from Sketches: several drawings keyed on the rig, one key per drawing.

``sketch2pose.pose_from_sketches(directory=, files=[{"name": ...}], frame_start=, frame_step=)``
(operator search "Pose from Sketches"): the selected image files in the order given (by name
when picked in the file browser), every image of ``directory`` when no file is named, or, with
neither, the panel's Blender image when it is an image sequence or a movie (its frames). Each
drawing is fitted alone and the unsure readings are settled by the neighbours
(``calls_sequence.pose_sequence``, ``core.sequence``) where the core runs (the worker process,
as Pose from Sketch); then each drawing is keyed at ``frame_start + i * frame_step`` on the
active armature (the user's rig, retargeted) or, with none, on the SMPL-X armature
(``keys.key_sequence_steps``). The panel shows the progress over the drawings; Cancel (or Esc)
before the keys go in leaves the scene as it was; the whole sequence is one undo step.
Afterwards a key is corrected like a single pose: go to its frame (its drawing becomes the
shown result) and press Flip / Refit / Next Solution; the correction re-keys that frame.
"""
from __future__ import annotations

import os
import time

import bpy
from bpy.props import BoolProperty, CollectionProperty, IntProperty, StringProperty

from . import calls_sequence, jobs, keys, pose_operators, preferences, properties, scene, windows
from .core.errors import InputError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
MOVIE_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


def sequence_images(directory: str, names) -> list:
    """The drawings to key, in key order: the named files of ``directory`` as given, or, with
    no names, every image of ``directory`` by name. Raises InputError when there is none."""
    directory = bpy.path.abspath(directory or "")
    names = [n for n in (names or ()) if n]
    if names:
        paths = [os.path.join(directory, n) for n in names]
        missing = [p for p in paths if not os.path.isfile(p)]
        if missing:
            raise InputError(f"no such file: {missing[0]}")
        return paths
    if not directory or not os.path.isdir(directory):
        return []
    return [os.path.join(directory, n) for n in sorted(os.listdir(directory))
            if n.lower().endswith(IMAGE_EXTENSIONS)
            and os.path.isfile(os.path.join(directory, n))]


def blender_image_frames(image) -> tuple[list, str | None]:
    """A Blender image sequence's frame files (by frame number), or a movie's path:
    (paths, None) or ([], movie path)."""
    path = bpy.path.abspath(image.filepath, library=image.library) if image.filepath else ""
    if image.source == "MOVIE":
        if not os.path.isfile(path):
            raise InputError(f"movie {image.name!r}: its file {path} is missing")
        return [], path
    if image.source == "SEQUENCE":
        return calls_sequence.numbered_files(path), None
    raise InputError(f"image {image.name!r} is a single image: choose several files, a "
                     "folder, or an image sequence or movie")


def _target_rig(context):
    """The active armature when it is the user's rig (not the SMPL-X armature), else None."""
    obj = context.active_object
    settings = context.scene.sketch2pose
    if obj is None or obj.type != "ARMATURE" or obj == settings.armature or \
            obj.get(scene.PROP_RESULT):
        return None
    return obj


def apply_sequence(job, context, value):
    """The scene update of a sequence job: every key, a slice each."""
    from .core.sequence import key_frames
    results = value["results"]
    job.result, job.rest = results[0], value["rest"]
    job.frames = key_frames(len(results), job.frame_start, job.frame_step)
    sc = bpy.data.scenes.get(job.scene_name)
    rig = bpy.data.objects.get(job.rig_name) if job.rig_name else None
    status = windows.job_status()

    def progress(done, total):
        status.stage = f"Keying {done} of {total}"

    return keys.key_sequence_steps(context, sc.sketch2pose, results, job.frames, job.rest,
                                   rig=rig, progress=progress)


def sequence_message(job) -> str:
    results = job.value["results"]
    changed = sum(r.extras.get("sequence", {}).get("reading", "own") != "own" for r in results)
    target = job.rig_name or "the SMPL-X armature"
    return (f"Keyed {len(results)} drawings on {target}, frames {job.frames[0]}-"
            f"{job.frames[-1]}" + (f"; {changed} read as their neighbours suggest"
                                   if changed else "")
            + f" ({time.perf_counter() - job.started:.0f} s)")


class SequenceJob(jobs.Job):
    """The sequence's core call, then its keys; ``frames`` once the drawings are known (a
    movie's are counted where the core runs)."""

    def __init__(self, scene_name, kwargs, frame_start, frame_step, rig_name):
        super().__init__(scene_name, calls_sequence.pose_sequence, kwargs, apply_sequence,
                         sequence_message, undo_message="Pose from Sketches")
        self.frame_start, self.frame_step = int(frame_start), int(frame_step)
        self.frames = []
        self.rig_name = rig_name


class SKETCH2POSE_OT_pose_from_sketches(pose_operators.PosesSketches, bpy.types.Operator):
    """Pose several drawings (image files, a folder, an image sequence or a movie) and key one
    pose per drawing on the active rig or the SMPL-X armature"""
    bl_idname = "sketch2pose.pose_from_sketches"
    bl_label = "Pose from Sketches"
    bl_options = {"REGISTER"}      # the undo step is pushed when the keys are in

    directory: StringProperty(subtype="DIR_PATH", options={"SKIP_SAVE"})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement,
                              options={"HIDDEN", "SKIP_SAVE"})
    filter_image: BoolProperty(default=True, options={"HIDDEN", "SKIP_SAVE"})
    filter_movie: BoolProperty(default=True, options={"HIDDEN", "SKIP_SAVE"})
    filter_folder: BoolProperty(default=True, options={"HIDDEN", "SKIP_SAVE"})
    frame_start: IntProperty(name="First Frame", default=1,
                             description="The frame of the first drawing's key")
    frame_step: IntProperty(name="Frame Step", default=4, min=1,
                            description="Frames from one drawing's key to the next")
    use_neighbours: BoolProperty(
        name="Neighbours Settle Ambiguity", default=True,
        description="Where a drawing's facing or a limb's depth is unsure, read it as the "
                    "neighbouring drawings' poses suggest")

    def invoke(self, context, event):
        if self.files or self.directory or self._blender_image(context) is not None:
            return self.execute(context)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    @staticmethod
    def _blender_image(context):
        settings = context.scene.sketch2pose
        image = settings.image if settings.image_source == "IMAGE" else None
        return image if image is not None and image.source in ("SEQUENCE", "MOVIE") else None

    def _inputs(self, context):
        names = [f.name for f in self.files]
        movie = None
        images = sequence_images(self.directory, names)
        if len(names) == 1 and names[0].lower().endswith(MOVIE_EXTENSIONS):
            images, movie = [], images[0]
        if not images and movie is None and not names:
            image = self._blender_image(context)
            if image is not None:
                images, movie = blender_image_frames(image)
        if not images and movie is None:
            raise InputError("no drawings to pose: choose image files, a folder of images, "
                             "or an image sequence or movie")
        return images, movie

    def execute(self, context):
        def make_job():
            images, movie = self._inputs(context)
            rig = _target_rig(context)
            options = dict(properties.fit_options(context), facing="auto")
            kwargs = dict(images=images, movie=movie, options=options,
                          neighbours=self.use_neighbours,
                          threads=preferences.run_threads(context))
            return SequenceJob(context.scene.name, kwargs, self.frame_start, self.frame_step,
                               rig.name if rig is not None else "")
        return self.start(make_job)


CLASSES = (SKETCH2POSE_OT_pose_from_sketches,)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    keys.register()


def unregister():
    keys.unregister()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
