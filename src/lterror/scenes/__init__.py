"""Built-in procedural scenes in a renderer-neutral form (see :mod:`lterror.scenes.model`)."""

from lterror.scenes.model import Camera, Material, Mesh, Scene

__all__ = ["Camera", "Material", "Mesh", "Scene"]
