"""Make the bundled visual meshes of a URDF model: its mesh files decimated to binary STL.

    python scripts/bundle_meshes.py URDF MESH_DIR OUT_DIR [--triangles N]

reads every ``<visual><geometry><mesh filename=...>`` of URDF, loads the file of
that name from MESH_DIR (any format trimesh reads: Collada, OBJ, STL; trimesh
comes with the ``derive`` extra through yourdfpy), applies the file's own
scene transforms and units, decimates it by vertex clustering
(:func:`amv_codegen.replay.meshes.decimate_to`, deterministic) to at most N
triangles (default 6000; ``--triangles name=N`` for one file) and writes
``OUT_DIR/<stem>.stl``.  The replay page finds them there
(:func:`amv_codegen.replay.meshes.urdf_visuals`).  Borinot's were made with
(``tests/test_replay.py`` checks that this gives the bundled files byte for byte)::

    ROBOTS=$(python -c "from example_robot_data.robots_loader import getModelPath as g; \\
        print(g('borinot_description/urdf/borinot_flying_arm_2.urdf'))")
    python scripts/bundle_meshes.py src/amv_codegen/models/borinot/borinot_flying_arm_2.urdf \\
        $ROBOTS/borinot_description/meshes src/amv_codegen/models/borinot/meshes \\
        --triangles 6000 --triangles flying_arm_2__link1.dae=2500 --triangles flying_arm_2__link2.dae=2000
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from amv_codegen.replay.meshes import decimate_to, write_stl

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("urdf", type=Path)
    p.add_argument("mesh_dir", type=Path)
    p.add_argument("out_dir", type=Path)
    p.add_argument("--triangles", action="append", default=[], metavar="[NAME=]N")
    args = p.parse_args(argv)
    import trimesh

    budget, default = {}, 6000
    for item in args.triangles:
        if "=" in item:
            k, v = item.split("=", 1)
            budget[k] = int(v)
        else:
            default = int(item)
    names = sorted({m.get("filename").replace("\\", "/").rsplit("/", 1)[-1]
                    for m in ET.parse(args.urdf).getroot().iter("mesh") if m.get("filename")})
    args.out_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        src = args.mesh_dir / name
        mesh = trimesh.load(src, force="mesh")  # the scene's transforms applied, one mesh
        v, f = np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64)
        dv, df = decimate_to(v, f, max_faces=budget.get(name, default))
        out = args.out_dir / (name.rsplit(".", 1)[0] + ".stl")
        write_stl(out, dv, faces=df, header=f"{name} decimated from {f.shape[0]} to {df.shape[0]} triangles")
        print(f"{out}: {f.shape[0]} -> {df.shape[0]} triangles, {out.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
