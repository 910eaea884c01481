"""Blender (headless): import an OpenVDB file as a volume object and mesh its level set.

    blender -b --python scripts/blender_vdb.py -- FILE.vdb

Prints one line `BLENDER_VDB {json}`: the volume's grids (name, type), and the vertex count and
bounding box of the mesh Blender's Volume to Mesh modifier makes of grid "surface" at 0.
"""
import json
import sys

import bpy

path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.object.volume_import(filepath=path)
vol_obj = bpy.context.active_object
vol = vol_obj.data
vol.grids.load()
grids = [(g.name, g.data_type) for g in vol.grids]
mesh = bpy.data.objects.new("surface", bpy.data.meshes.new("surface"))
bpy.context.scene.collection.objects.link(mesh)
mod = mesh.modifiers.new("to_mesh", "VOLUME_TO_MESH")
mod.object = vol_obj
mod.grid_name = "surface"
mod.resolution_mode = "GRID"
mod.threshold = 0.0
evaluated = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
co = [v.co for v in evaluated.vertices]
box = [[min(c[a] for c in co) for a in range(3)], [max(c[a] for c in co) for a in range(3)]] if co else None
print("BLENDER_VDB " + json.dumps({"grids": grids, "error": vol.grids.error_message,
                                   "vertices": len(co), "bbox": box}))
