"""Blender side of Anthropose (imports bpy).  ``rig`` holds pure functions on
bpy data; the rest (properties, operators, panels, overlay) is registered by
:func:`register`."""


def register():
    from . import registration
    registration.register()


def unregister():
    from . import registration
    registration.unregister()
