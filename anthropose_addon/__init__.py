"""Anthropose: a posed rig with a person's proportions from one photo.

Blender extension.  ``bpy`` is imported only inside :func:`register` and
:func:`unregister`, so ``import anthropose_addon.estimator`` works in a
plain Python with numpy and scipy (the estimator knows nothing of Blender).
"""


def register():
    from . import blender
    blender.register()


def unregister():
    from . import blender
    blender.unregister()
