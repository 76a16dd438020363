"""A neutral :class:`~lterror.scenes.model.Scene` built into Blender's data with ``bpy.data``
alone (after a factory reset with an empty file): meshes from vertex lists, node materials, the
camera and a black world.

Translation (checked against Mitsuba 3 on ``cornell`` and ``caustic``, docs/cycles.md):

- ``diffuse``: Diffuse BSDF with roughness 0 (Lambert); ``dielectric``/``rough_dielectric``:
  Glass BSDF (GGX, roughness = sqrt(alpha): Blender's roughness is the square root of the GGX
  alpha; IOR = ``ior / exterior_ior``, the back side's index over the front side's);
  ``conductor``/``rough_conductor``: Glossy BSDF (GGX, no Fresnel, tinted by the reflectance), as
  Mitsuba's ``conductor`` with ``material = "none"``; ``glossy``: a Mix Shader (factor
  ``specular``) of the diffuse base and a white GGX Glossy BSDF.
- An emitter: its material plus an Emission shader of strength 1 (radiance = the colour) on the
  front side only (a Backfacing mix), with emission sampling ``FRONT``: the model's lights are
  one-sided, Cycles' emission is two-sided.
- Smooth meshes get the model's normals as custom normals; every object's shadow-terminator
  geometry offset (Cycles' default 0.1 moves ray origins on smooth meshes) is 0.
- The camera: Blender looks down its local -z with +y up; the model's fov spans the smaller
  image axis (``sensor_fit``).
"""

from __future__ import annotations

import math

import numpy as np

from lterror.errors import RenderError
from lterror.render.base import check_scene
from lterror.scenes.model import Material, Scene

#: the material kinds this module translates; any other is refused by name
KINDS = ("diffuse", "dielectric", "rough_dielectric", "conductor", "rough_conductor", "glossy")


def _bsdf(nodes, material: Material):
    k = material.kind
    if k == "diffuse":
        node = nodes.new("ShaderNodeBsdfDiffuse")
        node.inputs["Color"].default_value = (*map(float, material.reflectance), 1.0)
        node.inputs["Roughness"].default_value = 0.0
    elif k in ("dielectric", "rough_dielectric"):
        node = nodes.new("ShaderNodeBsdfGlass")
        node.distribution = "GGX"
        node.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        # Cycles' IOR is the ratio of the back side's index to the front side's
        node.inputs["IOR"].default_value = float(material.ior) / float(getattr(material, "exterior_ior", 1.0))
        node.inputs["Roughness"].default_value = 0.0 if k == "dielectric" else math.sqrt(float(material.alpha))
    elif k in ("conductor", "rough_conductor"):
        node = nodes.new("ShaderNodeBsdfAnisotropic")  # "Glossy BSDF" in Blender 4
        node.distribution = "GGX"
        node.inputs["Color"].default_value = (*map(float, material.reflectance), 1.0)
        node.inputs["Roughness"].default_value = 0.0 if k == "conductor" else math.sqrt(float(material.alpha))
    elif k == "glossy":
        # (1 - w) Lambert(reflectance) + w white GGX, no Fresnel: a Mix Shader with factor w
        node = nodes.new("ShaderNodeMixShader")
        node.inputs[0].default_value = float(getattr(material, "specular", 0.0))
        base = _bsdf(nodes, Material("diffuse", reflectance=material.reflectance))
        lobe = _bsdf(nodes, Material("rough_conductor", reflectance=(1.0, 1.0, 1.0), alpha=material.alpha))
        links = nodes.id_data.links
        links.new(base.outputs[0], node.inputs[1])
        links.new(lobe.outputs[0], node.inputs[2])
    else:
        raise RenderError(f"material kind {k!r} has no Cycles translation; the cycles renderer takes "
                          f"{', '.join(KINDS)}")
    return node


def _material(bpy, name: str, material: Material, emission=None):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    shader = _bsdf(nt.nodes, material).outputs[0]
    if emission is not None:
        light = nt.nodes.new("ShaderNodeEmission")
        light.inputs["Color"].default_value = (*map(float, emission), 1.0)
        light.inputs["Strength"].default_value = 1.0
        front = nt.nodes.new("ShaderNodeAddShader")
        nt.links.new(light.outputs[0], front.inputs[0])
        nt.links.new(shader, front.inputs[1])
        side = nt.nodes.new("ShaderNodeNewGeometry")
        mix = nt.nodes.new("ShaderNodeMixShader")  # factor 1 (back side) picks the second shader
        nt.links.new(side.outputs["Backfacing"], mix.inputs[0])
        nt.links.new(front.outputs[0], mix.inputs[1])
        nt.links.new(shader, mix.inputs[2])
        shader = mix.outputs[0]
        mat.cycles.emission_sampling = "FRONT"
    nt.links.new(shader, out.inputs["Surface"])
    return mat


def look_at(origin, target, up) -> np.ndarray:
    """The 4x4 camera-to-world matrix of a Blender camera (looking down its -z, +y up)."""
    o, t, u = (np.asarray(v, dtype=np.float64) for v in (origin, target, up))
    z = o - t
    z /= np.linalg.norm(z)
    x = np.cross(u, z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, o
    return m


def build_scene(bpy, scene: Scene, resolution: tuple[int, int]) -> None:
    """Fill the (empty) current Blender scene with a neutral scene."""
    import mathutils

    check_scene(scene)
    for name, m in scene.materials.items():
        if m.kind not in KINDS:
            raise RenderError(f"scene {scene.name!r}: material {name!r} has kind {m.kind!r}, which the cycles "
                              f"renderer does not translate; it takes {', '.join(KINDS)}")
    sc = bpy.context.scene
    for i, m in enumerate(scene.meshes):
        me = bpy.data.meshes.new(m.name)
        me.from_pydata([tuple(map(float, v)) for v in np.asarray(m.vertices)], [],
                       [tuple(map(int, f)) for f in np.asarray(m.faces)])
        me.update()
        if m.normals is not None:
            me.shade_smooth()
            me.normals_split_custom_set_from_vertices([tuple(map(float, n)) for n in np.asarray(m.normals)])
        me.materials.append(_material(bpy, f"m{i}_{m.material}", scene.materials[m.material], m.emission))
        ob = bpy.data.objects.new(m.name, me)
        ob.cycles.shadow_terminator_geometry_offset = 0.0
        sc.collection.objects.link(ob)
    cam = scene.camera
    data = bpy.data.cameras.new("camera")
    ob = bpy.data.objects.new("camera", data)
    sc.collection.objects.link(ob)
    sc.camera = ob
    ob.matrix_world = mathutils.Matrix(look_at(cam.origin, cam.target, cam.up).tolist())
    w, h = resolution
    data.sensor_fit = "HORIZONTAL" if w <= h else "VERTICAL"
    data.angle = math.radians(float(cam.fov))
    world = bpy.data.worlds.new("black")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    sc.world = world
