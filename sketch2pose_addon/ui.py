"""The 3D View sidebar tab "Sketch2Pose" (the status-bar progress is set by the job)."""
import bpy

from . import correction_operators, jobs, joints_mesh, overlay, preferences, properties, \
    retarget_link, windows


def _retarget_box():
    """The retarget package's panel box, when it is installed beside the add-on."""
    ui = retarget_link.ui_module()
    return getattr(ui, "draw_retarget_box", None) if ui is not None else None


def draw_progress(layout, status, text=None):
    if text is None:
        text = status.stage if status.stage == windows.LOADING else \
            f"{status.stage} {status.progress * 100:.0f}%"
    if hasattr(layout, "progress"):           # Blender 4.0+
        layout.progress(factor=status.progress, type="BAR", text=text)
    else:
        layout.label(text=text, icon="TIME")


class SKETCH2POSE_PT_main(bpy.types.Panel):
    bl_label = "Sketch2Pose"
    bl_idname = "SKETCH2POSE_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Sketch2Pose"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.sketch2pose
        status = context.window_manager.sketch2pose_job
        jobs.prewarm()             # the tab is open: load the core before the first press

        col = layout.column(align=True)
        col.row(align=True).prop(settings, "image_source", expand=True)
        if settings.image_source == "FILE":
            col.prop(settings, "image_path", text="")
        else:
            col.template_ID(settings, "image", open="image.open")
        col.prop(settings, "keypoints_path", text="Joints")
        col.row(align=True).prop(settings, "figures", expand=True)

        row = layout.row(align=True)
        row.scale_y = 1.5
        if jobs.current_job() is not None:
            draw_progress(row, status)
            row.operator("sketch2pose.cancel", text="", icon="CANCEL")
        else:
            row.operator("sketch2pose.pose_from_sketch", icon="ARMATURE_DATA")
            # several drawings keyed on the active rig (a file browser, or the panel's image
            # when it is an image sequence or a movie)
            row.operator("sketch2pose.pose_from_sketches", text="", icon="RENDER_ANIMATION")
        # the message line is always there, so the panel keeps its height from press to result
        # (a panel that grows or shrinks has the next sub-panel's header drawn over it until
        # Blender has moved it)
        box = layout.box()
        if jobs.current_job() is not None:
            box.label(text="Posing in the background", icon="TIME")
        elif status.message:
            box.label(text=status.message, icon="ERROR" if status.message_is_error else "INFO")
        else:
            box.label(text="Pick a sketch, then press Pose", icon="INFO")


class _SubPanel:
    """A box of the Sketch2Pose tab."""
    bl_parent_id = "SKETCH2POSE_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Sketch2Pose"


class _ResultSubPanel(_SubPanel):
    """A box of the Sketch2Pose tab shown once a result is in the scene."""
    @classmethod
    def poll(cls, context):
        return properties.result_armature(context) is not None


class SKETCH2POSE_PT_contacts(_ResultSubPanel, bpy.types.Panel):
    """The result's self-contacts, one line each; the header's box shows them over the sketch.

    A sub-panel of its own: a list that grows and shrinks inside the main panel's draw made
    Blender place the next sub-panel's header over it until the region was redrawn."""
    bl_label = "Contacts"

    def draw_header(self, context):
        self.layout.prop(context.scene.sketch2pose, "show_contacts", text="")

    def draw(self, context):
        arm = overlay.result_armature(context)
        result = overlay.stored_result(arm) if arm is not None else None
        contacts = result.contacts if result is not None else []
        suggested = overlay.suggested_contacts(result) if result is not None else []
        col = self.layout.column(align=True)
        col.active = context.scene.sketch2pose.show_contacts
        if not contacts and not suggested:
            col.label(text="No self-contact found")
        for i, c in enumerate(contacts):
            row = col.row(align=True)
            row.label(text=overlay.contact_label(c), icon="HAND" if c.touch else "DOT")
            # one click lets a contact go that the drawing does not show (refits without it)
            row.operator("sketch2pose.release_contact", text="", icon="X").index = i
        for i, c in enumerate(suggested):
            row = col.row(align=True)
            row.label(text=overlay.suggestion_label(c), icon="QUESTION")
            # found but not sure: one click closes it (refits with it)
            row.operator("sketch2pose.accept_contact", text="", icon="CHECKMARK").index = i
        # and one puts a hand where the drawing shows it touching (refits with it)
        touch = context.scene.sketch2pose_correct
        row = self.layout.row(align=True)
        row.operator_context = "INVOKE_DEFAULT"
        row.prop(touch, "touch_hand", text="")
        row.prop(touch, "touch_part", text="")
        op = row.operator("sketch2pose.add_contact", text="Touch")
        op.hand, op.part = touch.touch_hand, touch.touch_part


class SKETCH2POSE_PT_options(_SubPanel, bpy.types.Panel):
    bl_label = "Options"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.sketch2pose
        layout.prop(settings, "mode")
        col = layout.column()
        col.active = settings.mode == "SKETCH2POSE"
        col.prop(settings, "lambda_f")
        col.prop(settings, "use_contacts")
        sub = col.column()
        sub.active = settings.use_contacts
        sub.prop(settings, "close_unsure_contacts")
        layout.prop(settings, "quality")
        prefs = preferences.get(context)
        body = "Free body" if prefs is None or prefs.body == "FREE" else "SMPL-X model file"
        layout.label(text=f"Body: {body} (add-on preferences)", icon="OUTLINER_OB_ARMATURE")


def _result_extras(arm) -> dict:
    """``extras`` of the result stored on the armature ({} when there is none); the result as
    the overlay parsed it, once per change (panels draw often)."""
    result = overlay.stored_result(arm)
    return (result.extras or {}) if result is not None else {}


class SKETCH2POSE_PT_correct(_ResultSubPanel, bpy.types.Panel):
    """Depth flips, facing, swapped limbs, alternatives, edited joints and pins
    (``correction_operators``)."""
    bl_label = "Correct the Pose"

    def draw(self, context):
        layout = self.layout
        layout.operator_context = "INVOKE_DEFAULT"   # modal re-solves: the panel goes on
        job = jobs.current_job()
        if job is not None and job.request is None:  # a correction runs
            layout.label(text="Re-solving: Esc cancels", icon="TIME")
        arm = properties.result_armature(context)
        pb = context.active_pose_bone
        if pb is not None and pb.id_data == arm:
            row = layout.row(align=True)
            joint = correction_operators.keypoint_of_bone(pb.name)
            sub = row.row(align=True)
            sub.enabled = joint is not None
            op = sub.operator("sketch2pose.flip_depth", icon="ARROW_LEFTRIGHT",
                              text="Flip")
            if joint is not None:
                op.joint = joint
            row.prop(pb, "sketch2pose_pinned", toggle=True,
                     icon="PINNED" if pb.sketch2pose_pinned else "UNPINNED")
        col = layout.column(align=True)
        col.label(text="Flip Depth:", icon="ARROW_LEFTRIGHT")
        for label, part in correction_operators.LIMB_BUTTONS:
            split = col.split(factor=0.36, align=True)
            split.label(text=label)
            row = split.row(align=True)
            for side in ("left", "right"):
                row.operator("sketch2pose.flip_depth", text=side.capitalize()).joint = \
                    f"{side}_{part}"
        row = col.row(align=True)
        row.operator("sketch2pose.flip_depth", text="Torso").joint = "neck"
        row.operator("sketch2pose.flip_depth", text="Head").joint = "head"
        col = layout.column(align=True)
        extras = _result_extras(arm)
        facing = extras.get("facing") or {}
        if facing.get("unsure"):
            # the network's facing is a guess here: the likeliest one-click fix, lit
            col.label(text=f"Facing unsure ({100 * facing.get('confidence', 0.5):.0f} %)",
                      icon="QUESTION")
            col.alert = True
        col.operator("sketch2pose.flip_facing", icon="MOD_MIRROR")
        col.alert = False
        row = col.row(align=True)
        # a pair's button stays pressed while it is read swapped against the first reading
        swapped = set(extras.get("swapped") or ())
        for limbs in ("arms", "legs"):
            row.operator("sketch2pose.swap_sides", text=f"Swap {limbs.title()}",
                         icon="UV_SYNC_SELECT", depress=limbs in swapped).limbs = limbs
        col.operator("sketch2pose.next_solution", icon="FILE_REFRESH")
        correct_settings = context.scene.sketch2pose_correct
        joints = joints_mesh.joints_object(context)
        row = layout.row(align=True)
        if joints is not None and context.edit_object == joints:
            row.operator("sketch2pose.mark_joints", text="Not Drawn").drawn = False
            row.operator("sketch2pose.mark_joints", text="Drawn").drawn = True
            row = layout.row(align=True)
        else:
            row.operator("sketch2pose.edit_joints", icon="EDITMODE_HLT")
        row.operator("sketch2pose.refit", icon="FILE_REFRESH")
        row = layout.row(align=True)
        row.prop(correct_settings, "auto_refit")
        row.operator("sketch2pose.pin_bones", text="", icon="PINNED").pin = True
        row.operator("sketch2pose.pin_bones", text="", icon="UNPINNED").pin = False


class SKETCH2POSE_PT_adjust(_ResultSubPanel, bpy.types.Panel):
    bl_label = "Hands and Head"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.sketch2pose
        for side in ("left", "right"):
            row = layout.row(align=True)
            row.prop(settings, f"{side}_hand_preset", text=side.capitalize())
            sub = row.row(align=True)
            sub.active = getattr(settings, f"{side}_hand_preset") not in ("FITTED", "FLAT")
            sub.prop(settings, f"{side}_hand_curl", text="")
        layout.prop(settings, "head_turn", slider=True)
        layout.operator("sketch2pose.keyframe_pose", icon="KEY_HLT")


class SKETCH2POSE_PT_export(_ResultSubPanel, bpy.types.Panel):
    bl_label = "Export"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        col = self.layout.column(align=True)
        col.operator("sketch2pose.export_smplx", text="SMPL-X (.json + .npz)", icon="EXPORT")
        col.operator("sketch2pose.export_bvh", text="BVH", icon="EXPORT")
        col.operator("sketch2pose.export_fbx", text="FBX", icon="EXPORT")


class SKETCH2POSE_PT_retarget(_SubPanel, bpy.types.Panel):
    bl_label = "Retarget"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        return _retarget_box() is not None

    def draw(self, context):
        _retarget_box()(self.layout, context)


def draw_object_menu(self, context):
    """Object menu entries, so menu search (F3) finds "Pose from Sketch" and "Pose from
    Sketches" too."""
    self.layout.separator()
    self.layout.operator("sketch2pose.pose_from_sketch", icon="ARMATURE_DATA")
    self.layout.operator("sketch2pose.pose_from_sketches", icon="RENDER_ANIMATION")


CLASSES = (SKETCH2POSE_PT_main, SKETCH2POSE_PT_contacts, SKETCH2POSE_PT_options,
           SKETCH2POSE_PT_correct, SKETCH2POSE_PT_adjust, SKETCH2POSE_PT_export,
           SKETCH2POSE_PT_retarget)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.VIEW3D_MT_object.append(draw_object_menu)
    overlay.register()          # the contacts over the sketch (not in background mode)


def unregister():
    overlay.unregister()
    bpy.types.VIEW3D_MT_object.remove(draw_object_menu)
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
