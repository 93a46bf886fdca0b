"""gtex Gaussian splats: import splat files and bake Gaussian textures onto meshes by driving the gtex
binary. Modules: ``preferences`` (binary path, output folder), ``binary`` (find and run gtex, progress
protocol, cancel), ``imp`` (import operator, splat object, EEVEE render setup), ``exp`` (bake operator,
mesh export), ``panel`` (the sidebar: bake settings, estimate, bake and import; the binary check), ``imp.follow`` (bound splats that follow their deforming mesh), ``imp.relight`` (relightable splats relit with the scene's lights), ``com.conversions`` (the only place for axes, quaternion orders, activations and cameras).
"""

import bpy

from . import panel, preferences
from .exp import bake
from .imp import follow, relight, view
from .imp import operator as imp_operator

CLASSES = (preferences.GTEX_AddonPreferences, imp_operator.GTEX_OT_import_splats, bake.GTEX_OT_bake, relight.GTEX_OT_relight)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.TOPBAR_MT_file_import.append(imp_operator.menu_func)
    bpy.types.VIEW3D_MT_object.append(bake.menu_func)
    panel.register()
    follow.register_handler()
    view.register()


def unregister():
    panel.unregister()
    follow.unregister_handler()
    view.unregister()
    bpy.types.VIEW3D_MT_object.remove(bake.menu_func)
    bpy.types.TOPBAR_MT_file_import.remove(imp_operator.menu_func)
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
