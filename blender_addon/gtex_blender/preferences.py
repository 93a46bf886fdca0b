"""Add-on preferences: where the gtex binary is, and where outputs go."""

import os

import bpy

from . import binary


class GTEX_AddonPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    binary_path: bpy.props.StringProperty(
        name="gtex binary",
        description="Path to the gtex executable (empty: GTEX_BIN, the bundled binary, then PATH)",
        subtype="FILE_PATH",
        default="",
    )

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "binary_path")
        try:
            col.label(text="Using: " + binary.find_binary(self.binary_path))
        except binary.GtexError as e:
            col.label(text=str(e), icon="ERROR")
        col.label(text="Outputs: " + output_dir())
        col.operator("preferences.gtex_check_binary")


def prefs(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None


def gtex_binary(context=None):
    p = prefs(context)
    return binary.find_binary(p.binary_path if p else "")


def output_dir():
    """The extension's user folder (``extension_path_user``), or a temporary folder when the add-on is
    loaded as a plain module (tests outside the extension system)."""
    try:
        return bpy.utils.extension_path_user(__package__, path="", create=True)
    except (ValueError, AttributeError, TypeError):
        import tempfile

        d = os.path.join(tempfile.gettempdir(), "gtex_blender")
        os.makedirs(d, exist_ok=True)
        return d
