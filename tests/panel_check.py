"""A checking stand-in for Blender's ``UILayout``, to run the sidebar's draw code in the bpy
module (Blender builds a real layout only while a window draws).

``draw_panels(ui)`` runs each panel of the add-on's ``ui`` module that polls true on a
``CheckingLayout``, which looks up every name the draw code uses in the RNA of the Blender
running it: icons, operators and their properties (enum values among the items), the
properties drawn with ``prop``, ``UILayout`` attributes. An icon or property renamed between
Blender versions fails there instead of in the artist's sidebar. Used by tests/test_panels.py,
tests/test_addon.py and the install test of ``build.py`` (bpy 4.2, 5.0.1 and 5.2.3). No pytest
here: the install test loads this file by path into a bare bpy environment.
"""
import bpy


class CheckingLayout:
    """A stand-in for Blender's ``UILayout`` (which exists only while a window draws) that
    checks every name a panel's draw code uses against the RNA of the Blender running the
    tests: icons, operators and their properties (enum values included), the properties
    drawn with ``prop``. It records what was drawn."""

    _ICONS = None

    def __init__(self, drawn):
        if CheckingLayout._ICONS is None:
            fn = bpy.types.UILayout.bl_rna.functions["label"]
            CheckingLayout._ICONS = set(fn.parameters["icon"].enum_items.keys())
        object.__setattr__(self, "drawn", drawn)

    def __setattr__(self, name, value):       # only what UILayout has
        assert name in bpy.types.UILayout.bl_rna.properties, f"UILayout has no {name!r}"

    def _icon(self, icon):
        assert icon in self._ICONS, f"icon {icon!r} is not one of this Blender's"

    def _sub(self, *args, **kw):
        return CheckingLayout(self.drawn)

    row = column = box = split = _sub

    def separator(self, **kw):
        pass

    def label(self, text="", icon="NONE", **kw):
        self._icon(icon)
        self.drawn.append(("label", text))

    def progress(self, **kw):
        self.drawn.append(("progress", kw.get("text", "")))

    def prop(self, data, attr, text=None, icon="NONE", **kw):
        self._icon(icon)
        assert attr in data.bl_rna.properties, f"{data!r} has no property {attr!r}"
        self.drawn.append(("prop", attr))

    def operator(self, idname, text=None, icon="NONE", **kw):
        self._icon(icon)
        module, name = idname.split(".")
        assert name in dir(getattr(bpy.ops, module)), f"no operator {idname}"
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        self.drawn.append(("operator", idname, text))
        return CheckingProps(rna)

    def template_list(self, listtype, list_id, data, prop, active_data, active_prop, **kw):
        assert hasattr(bpy.types, listtype), f"no UIList {listtype}"
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties


class CheckingProps:
    """An operator button's properties: only the operator's own, enum values among its items."""

    def __init__(self, rna):
        object.__setattr__(self, "rna", rna)

    def __setattr__(self, name, value):
        assert name in self.rna.properties, f"{self.rna.identifier} has no property {name!r}"
        p = self.rna.properties[name]
        if p.type == "ENUM" and not p.is_enum_flag:
            items = p.enum_items.keys() or None    # dynamic items list as empty here
            assert items is None or value in items, f"{name}={value!r} not in {list(items)}"


def draw_panels(ui) -> dict:
    """Each sidebar panel of the add-on's ``ui`` module that polls true in the current
    context, drawn into a checking layout: {panel class name: what it drew}."""
    panels = [c for c in vars(ui).values() if isinstance(c, type)
              and issubclass(c, bpy.types.Panel) and c.__module__ == ui.__name__]
    assert len(panels) >= 6
    drawn = {}
    for cls in panels:
        if hasattr(cls, "poll") and not cls.poll(bpy.context):
            continue
        layout = CheckingLayout([])
        fake = type("PanelSelf", (), {"layout": layout})()
        if hasattr(cls, "draw_header"):
            cls.draw_header(fake, bpy.context)
        cls.draw(fake, bpy.context)
        drawn[cls.__name__] = layout.drawn
    return drawn
