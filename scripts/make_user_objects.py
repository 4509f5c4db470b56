"""Write example user objects, authored in centimetres like many real meshes:

    OUT/orange_cm.obj          a 4 cm-radius fruit (a UV sphere), in cm: load it as orange_cm.obj@0.01
    OUT/bottle/bottle.urdf     a bottle in the original benchmark's URDF layout: links bottle_body and
                               bottle_cap on the revolute bottle_cap_joint, OBJ meshes in cm with
                               scale="0.01 0.01 0.01", and <mass> beside <inertial> (which MuJoCo's
                               own URDF import rejects; vtdexmanip reads it with sim/urdf.py)
    OUT/bottle/{body,shoulder,neck,cap}.obj

Usage:
    .venv/bin/python scripts/make_user_objects.py OUT
    vtdex train --task table_reorient --object OUT/orange_cm.obj@0.01 --iterations 3 --num-envs 8 --out runs/orange
    vtdex eval runs/orange --episodes 2
    vtdex train --task bottle_cap --object OUT/bottle/bottle.urdf --iterations 3 --num-envs 8 --out runs/my_bottle
    vtdex eval runs/my_bottle --episodes 2
"""

from __future__ import annotations

import argparse
import math
import os


def sphere_obj(path: str, radius: float, n_lat: int = 16, n_lon: int = 24) -> str:
    """A closed UV sphere around the origin (outward triangles)."""
    verts = [(0.0, 0.0, radius)]
    for i in range(1, n_lat):
        th = math.pi * i / n_lat
        verts += [(radius * math.sin(th) * math.cos(2 * math.pi * k / n_lon),
                   radius * math.sin(th) * math.sin(2 * math.pi * k / n_lon), radius * math.cos(th))
                  for k in range(n_lon)]
    verts.append((0.0, 0.0, -radius))

    def ring(i: int, k: int) -> int:  # 1-based OBJ index of ring i (1..n_lat-1), longitude k
        return 2 + (i - 1) * n_lon + k % n_lon

    south = len(verts)
    faces = []
    for k in range(n_lon):
        faces.append((1, ring(1, k), ring(1, k + 1)))
        faces.append((south, ring(n_lat - 1, k + 1), ring(n_lat - 1, k)))
        for i in range(1, n_lat - 1):
            faces.append((ring(i, k), ring(i + 1, k), ring(i + 1, k + 1)))
            faces.append((ring(i, k), ring(i + 1, k + 1), ring(i, k + 1)))
    _write_obj(path, verts, faces)
    return path


def frustum_obj(path: str, r0: float, r1: float, z0: float, z1: float, n: int = 32) -> str:
    """A closed truncated cone (a cylinder when r0 == r1) about z from z0 (radius r0) to z1 (radius r1)."""
    verts = [(r0 * math.cos(2 * math.pi * k / n), r0 * math.sin(2 * math.pi * k / n), z0) for k in range(n)]
    verts += [(r1 * math.cos(2 * math.pi * k / n), r1 * math.sin(2 * math.pi * k / n), z1) for k in range(n)]
    verts += [(0.0, 0.0, z0), (0.0, 0.0, z1)]
    bottom, top = 2 * n + 1, 2 * n + 2
    faces = []
    for k in range(n):
        i, j = k + 1, (k + 1) % n + 1
        faces += [(i, j, j + n), (i, j + n, i + n), (bottom, j, i), (top, i + n, j + n)]
    _write_obj(path, verts, faces)
    return path


def _write_obj(path: str, verts, faces) -> None:
    with open(path, "w") as fh:
        fh.write(f"# {os.path.basename(path)}: units cm\n")
        fh.writelines(f"v {x:.5f} {y:.5f} {z:.5f}\n" for x, y, z in verts)
        fh.writelines(f"f {a} {b} {c}\n" for a, b, c in faces)


def _piece(mesh: str, rgba: str, z: float = 0.0) -> str:
    geometry = f'<geometry><mesh filename="{mesh}" scale="1.0E-02 1.0E-02 1.0E-02"/></geometry>'
    origin = f'<origin xyz="0 0 {z:g}" rpy="0 0 0"/>'
    return (f'    <visual>{origin}{geometry}<material name=""><color rgba="{rgba}"/></material></visual>\n'
            f"    <collision>{origin}{geometry}</collision>\n")


def bottle_urdf(folder: str) -> str:
    """A 500 ml-like bottle (body r 3.2 cm, cap r 1.6 cm, cap top 16.6 cm), meshes in cm."""
    os.makedirs(folder, exist_ok=True)
    frustum_obj(os.path.join(folder, "body.obj"), 3.2, 3.2, 0.0, 11.0)
    frustum_obj(os.path.join(folder, "shoulder.obj"), 3.2, 1.4, 11.0, 14.0)
    frustum_obj(os.path.join(folder, "neck.obj"), 1.4, 1.4, 14.0, 15.0)
    frustum_obj(os.path.join(folder, "cap.obj"), 1.6, 1.6, 15.0, 16.4)
    body, cap = "0.55 0.75 0.9 1", "0.1 0.3 0.8 1"
    text = ('<?xml version="1.0"?>\n<robot name="root">\n'
            '  <link name="bottle_body">\n'
            '    <inertial><origin xyz="0 0 0" rpy="0 0 0"/></inertial>\n'
            '    <mass value="1.00E-02"/>\n'
            + _piece("body.obj", body) + _piece("shoulder.obj", body)
            + _piece("neck.obj", body) +
            '  </link>\n'
            '  <link name="bottle_cap">\n'
            '    <origin xyz="0 0 0.002" rpy="0 0 0"/>\n'
            '    <mass value="2.00E-02"/>\n'
            + _piece("cap.obj", cap, z=0.002) +
            '  </link>\n'
            '  <joint name="bottle_cap_joint" type="revolute">\n'
            '    <origin xyz="0 0 0" rpy="0 0 0"/>\n'
            '    <parent link="bottle_body"/>\n'
            '    <child link="bottle_cap"/>\n'
            '    <axis xyz="0 0 1"/>\n'
            '    <limit lower="0.00" upper="6.28"/>\n'
            '    <dynamics damping="0.05"/>\n'
            '  </joint>\n'
            '</robot>\n')
    path = os.path.join(folder, "bottle.urdf")
    with open(path, "w") as fh:
        fh.write(text)
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", help="folder to write the example objects into")
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    orange = sphere_obj(os.path.join(args.out, "orange_cm.obj"), 4.0)
    bottle = bottle_urdf(os.path.join(args.out, "bottle"))
    print(f"written: {orange} (load as {orange}@0.01)")
    print(f"written: {bottle}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
