"""Built-in procedural scenes in a renderer-neutral form (see :mod:`lterror.scenes.model`).

:func:`builtin_scene` builds one by name; :data:`BUILTIN_SCENES` lists them with their documented
parameters.
"""

from lterror.scenes.builtin import BUILTIN_SCENES, BuiltinScene, SceneParameter, builtin_scene
from lterror.scenes.model import Camera, Material, Mesh, Scene

__all__ = ["BUILTIN_SCENES", "BuiltinScene", "Camera", "Material", "Mesh", "Scene", "SceneParameter",
           "builtin_scene"]
