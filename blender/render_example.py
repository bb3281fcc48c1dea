"""Render a finished ``stylebrush run`` with Blender Cycles: the original texture and the
stylized one, side by side, on the run's exported mesh (``stylized.glb``).

Run with Blender's interpreter (the bpy venv of ``make test``), e.g. for the README picture::

    .venv-blender/bin/python blender/render_example.py out/blender_example \\
        docs/images/blender_spot.png --size 512 --samples 32
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import bpy
from mathutils import Matrix, Vector


def import_glb(path: Path):
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(path))
    return next(o for o in bpy.data.objects if o not in before and o.type == "MESH")


def swap_texture(obj, png: Path) -> None:
    """Give ``obj`` its own material copy whose image texture is ``png`` (``grey``: a uniform
    mid-grey image, to tell shading and shadows from the texture)."""
    mat = obj.active_material.copy()
    obj.active_material = mat
    node = next(n for n in mat.node_tree.nodes if n.type == "TEX_IMAGE")
    if str(png) == "grey":
        node.image = bpy.data.images.new("grey", 4, 4)
        node.image.pixels[:] = [0.5, 0.5, 0.5, 1.0] * 16
    else:
        node.image = bpy.data.images.load(str(png))


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("output", type=Path)
    p.add_argument("--size", type=int, default=512, help="height in pixels (width: 2x)")
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--azimuth", type=float, default=35.0, help="camera azimuth, degrees")
    p.add_argument("--turn", type=float, default=180.0, help="object turn about Z, degrees")
    p.add_argument("--zoom", type=float, default=1.0, help="> 1: a close-up of the stylized "
                   "mesh alone (e.g. 4 for seams between UV islands), the camera this many "
                   "times closer, aimed at its centre")
    p.add_argument("--height", type=float, default=0.35, help="camera height over its target "
                   "as a fraction of its distance (negative: from below, e.g. -0.6 to look "
                   "under a head)")
    p.add_argument("--texture", type=Path, default=None, help="show the stylized mesh with "
                   "this image instead of its own texture (e.g. the seam overlay of "
                   "benchmarks/seams.py --overlay), or 'grey' for a uniform grey")
    a = p.parse_args(argv)
    glb = a.run_dir / "stylized.glb"
    if not glb.is_file():
        print(f"error: {glb} not found: give the folder of a finished stylebrush run",
              file=sys.stderr)
        return 2
    run = json.loads((a.run_dir / "run.json").read_text())
    original = Path(run["texture"])

    bpy.ops.wm.read_factory_settings(use_empty=True)
    after = import_glb(glb)
    before = import_glb(glb)
    swap_texture(before, original)
    if a.texture is not None:
        swap_texture(after, a.texture)
    # Side by side, same pose: before on the left, after on the right.
    corners = [after.matrix_world @ Vector(c) for c in after.bound_box]
    lo = Vector([min(c[i] for c in corners) for i in range(3)])
    hi = Vector([max(c[i] for c in corners) for i in range(3)])
    size = hi - lo
    gap = 1.15 * max(size.x, size.y)
    center = (lo + hi) / 2
    for o, dx in ((before, -gap / 2), (after, gap / 2)):
        # Turned about its centre so the face looks at the camera, then moved aside.
        o.matrix_world = (Matrix.Translation(center + Vector((dx, 0, 0)))
                          @ Matrix.Rotation(math.radians(a.turn), 4, "Z")
                          @ Matrix.Translation(-center) @ o.matrix_world)

    scene = bpy.context.scene
    cam_data = bpy.data.cameras.new("camera")
    cam_data.lens = 50
    cam = bpy.data.objects.new("camera", cam_data)
    scene.collection.objects.link(cam)
    az = math.radians(a.azimuth)
    dist = 1.9 * (gap + max(size.x, size.y)) / a.zoom
    target = center
    if a.zoom > 1:  # the stylized mesh alone, seen up close
        bpy.data.objects.remove(before)
        target = center + Vector((gap / 2, 0, 0))
    cam.location = target + Vector((dist * math.sin(az) * 0.35, -dist * math.cos(az),
                                    a.height * dist))
    direction = target - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam

    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (math.radians(50), math.radians(10), math.radians(30))
    scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("world")
    if not world.node_tree:
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.8, 0.8, 0.8, 1)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    scene.world = world

    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = a.samples
    scene.cycles.use_denoising = False
    scene.view_settings.view_transform = "Standard"  # texture colours as painted
    scene.render.resolution_x, scene.render.resolution_y = 2 * a.size, a.size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(a.output.resolve())
    a.output.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.render.render(write_still=True)
    print(f"wrote {a.output} (Cycles, {a.samples} samples, {2 * a.size}x{a.size})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
