"""URDF visual meshes for the replay page: found, checked against the model, decimated, quantised.

A bundled model written as a URDF (``models/<name>.toml`` with ``urdf = ...``)
may have visual meshes beside its URDF, in ``meshes/<stem>.stl`` (binary or
ASCII STL, made from the URDF's own mesh files by
``scripts/bundle_meshes.py``: the originals are often too large to ship).
:func:`visual_meshes` reads the URDF's ``<visual>`` elements (origin, mesh
file and scale, material colour), keeps those of the links the model has
(the URDF's root link is frame B), checks that the URDF's joints are the
model's (same names and origins), and returns for each visual its triangles,
decimated by vertex clustering (:func:`cluster_decimate`) until the whole set
fits :data:`MAX_TRIANGLES`, as int16 positions on the mesh's bounding box and
uint16/uint32 indices.  The page builds three.js ``BufferGeometry`` from them
(no hand-written WebGL); a link without a usable mesh, a model whose URDF
does not match, or a set larger than :data:`MAX_MESH_BYTES` keeps the simple
shapes drawn from the kinematics.
"""

from __future__ import annotations

import base64
import math
import tomllib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from amv_codegen.spec.model import ModelSpec, rpy_to_matrix
from amv_codegen.spec import files

__all__ = ["MAX_TRIANGLES", "MAX_MESH_BYTES", "Visual", "read_stl", "write_stl", "cluster_decimate", "decimate_to",
           "urdf_visuals", "bundled_urdf", "visual_meshes", "mesh_payload"]

#: Most triangles of all the meshes of one page (each mesh decimated in proportion to its size).
MAX_TRIANGLES = 24_000
#: Most bytes of mesh data (base64) in one page; a larger set falls back to the simple shapes.
MAX_MESH_BYTES = 1_500_000
#: Joint origins of the URDF and of the model agree to this (m, rad) when they are the same model.
_MATCH = 1e-9


@dataclass(frozen=True)
class Visual:
    """One ``<visual>`` mesh of a URDF link, in its link frame.

    Attributes
    ----------
    link : str
        The URDF link; ``frame`` says where the page attaches it.
    frame : str or int
        ``"base"`` (frame B) or the index of the arm link (0-based, chain order).
    origin_xyz, origin_rpy : tuple of float
        The visual's origin in the link frame (m, rad; URDF roll-pitch-yaw).
    mesh : Path
        The mesh file used (a bundled STL).
    scale : tuple of float
        The URDF ``scale`` of the mesh.
    color : tuple of float
        RGB in [0, 1] (the URDF material; grey without one).
    """

    link: str
    frame: object
    origin_xyz: tuple
    origin_rpy: tuple
    mesh: Path
    scale: tuple
    color: tuple


# --------------------------------------------------------------------------- STL


def read_stl(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a binary or ASCII STL file.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Vertices (V, 3) float64 (duplicates merged) and triangles (F, 3) int64.

    Raises
    ------
    ValueError
        The file is not a readable STL (the message names it).
    """
    path = Path(path)
    data = path.read_bytes()
    tri = None
    if len(data) >= 84:
        n = int(np.frombuffer(data[80:84], dtype="<u4")[0])
        if len(data) == 84 + 50 * n:
            rec = np.frombuffer(data[84:], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]), count=n)
            tri = rec["v"].astype(float)
    if tri is None:
        try:
            text = data.decode("ascii")
        except UnicodeDecodeError:
            raise ValueError(f"{str(path)!r}: not an STL file (neither binary nor ASCII)") from None
        nums = [line.split()[1:4] for line in text.splitlines() if line.strip().startswith("vertex")]
        if not nums or len(nums) % 3:
            raise ValueError(f"{str(path)!r}: not an STL file (no facets)")
        tri = np.array(nums, dtype=float).reshape(-1, 3, 3)
    verts, inverse = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
    return verts, inverse.reshape(-1, 3)


def write_stl(path: str | Path, vertices: np.ndarray, *, faces: np.ndarray, header: str = "") -> Path:
    """Write a binary STL (facet normals from the vertex order). Returns ``path``."""
    v = np.asarray(vertices, dtype=float)[np.asarray(faces, dtype=np.int64)]
    normal = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(length > 0, normal / np.where(length > 0, length, 1.0), 0.0)
    rec = np.zeros(v.shape[0], dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]))
    rec["n"], rec["v"] = normal, v
    head = header.encode("ascii", "replace")[:80].ljust(80, b" ")
    files.write_bytes(path, head + np.array([v.shape[0]], dtype="<u4").tobytes() + rec.tobytes())
    return Path(path)


# --------------------------------------------------------------------------- decimation


def cluster_decimate(vertices: np.ndarray, faces: np.ndarray, *, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering decimation: the vertices in one cube of side ``cell`` merge into their mean.

    Triangles whose corners fall into fewer than three cells disappear, and so do repeated ones.
    Deterministic (no random choice).

    Parameters
    ----------
    vertices : numpy.ndarray, shape (V, 3)
    faces : numpy.ndarray of int, shape (F, 3)
    cell : float
        Side of the grid's cubes, in the units of ``vertices`` (> 0).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        The merged vertices (V', 3) and triangles (F', 3), F' <= F.
    """
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    keys = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
    _, cluster = np.unique(keys, axis=0, return_inverse=True)
    cluster = cluster.reshape(-1)
    count = np.bincount(cluster).astype(float)
    merged = np.stack([np.bincount(cluster, weights=v[:, k]) for k in range(3)], axis=1) / count[:, None]
    g = cluster[f]
    keep = (g[:, 0] != g[:, 1]) & (g[:, 1] != g[:, 2]) & (g[:, 0] != g[:, 2])
    g = g[keep]
    # the same triangle twice (either orientation kept once, the first)
    _, first = np.unique(np.sort(g, axis=1), axis=0, return_index=True)
    g = g[np.sort(first)]
    used, remap = np.unique(g.reshape(-1), return_inverse=True)
    return merged[used], remap.reshape(-1, 3)


def decimate_to(vertices: np.ndarray, faces: np.ndarray, *, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """The finest :func:`cluster_decimate` with at most ``max_faces`` triangles (the mesh itself when it has no more).

    The cell is found by bisection on its logarithm (24 steps) between 1e-5 and 1 of the mesh's bounding box diagonal.
    """
    v, f = np.asarray(vertices, dtype=float), np.asarray(faces, dtype=np.int64)
    if f.shape[0] <= max_faces:
        return v, f
    diag = float(np.linalg.norm(np.ptp(v, axis=0))) or 1.0
    lo, hi = math.log(1e-5 * diag), math.log(diag)
    best = cluster_decimate(v, f, cell=diag)
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        cand = cluster_decimate(v, f, cell=math.exp(mid))
        if cand[1].shape[0] <= max_faces:
            best, hi = cand, mid
        else:
            lo = mid
    return best


# --------------------------------------------------------------------------- URDF


def _floats(text: str | None, n: int, default: float) -> tuple:
    if text is None:
        return (default,) * n
    vals = tuple(float(x) for x in text.split())
    return vals if len(vals) == n else (default,) * n


def bundled_urdf(name: str) -> Path | None:
    """The URDF of the bundled model file ``models/<name>.toml`` (its ``urdf`` key), or None."""
    models = resources.files("amv_codegen").joinpath("models")
    toml_file = models.joinpath(f"{name}.toml")
    try:
        data = tomllib.loads(toml_file.read_text(encoding="utf-8"))
    except (OSError, FileNotFoundError, tomllib.TOMLDecodeError):
        return None
    urdf = data.get("urdf")
    if not isinstance(urdf, str):
        return None
    path = Path(str(models)) / urdf
    return path if path.is_file() else None


def urdf_visuals(urdf: str | Path, spec: ModelSpec) -> list[Visual]:
    """The visual meshes of a URDF that the page can show for ``spec``.

    A visual is kept when its link is the URDF's root (frame B) or one of the
    model's arm links, and its mesh has a bundled STL: the file named by the
    URDF when it is an ``.stl`` beside the URDF, or ``meshes/<stem>.stl`` beside the URDF.

    Returns
    -------
    list of Visual
        Empty when the URDF's joints are not the model's (names and origins), or on an unreadable URDF.
    """
    urdf = Path(urdf)
    try:
        root = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError):
        return []
    materials = {}
    for m in root.findall("material"):
        c = m.find("color")
        if m.get("name") and c is not None:
            materials[m.get("name")] = _floats(c.get("rgba"), 4, 0.6)[:3]
    joints = {j.get("name"): j for j in root.findall("joint")}
    for sj in spec.joints:  # the same model: every joint of the spec, at the same origin
        j = joints.get(sj.name)
        if j is None:
            return []
        o = j.find("origin")
        xyz = _floats(None if o is None else o.get("xyz"), 3, 0.0)
        rpy = _floats(None if o is None else o.get("rpy"), 3, 0.0)
        # rpy compared as rotations (derive writes them normalised: -3.1416 may come back as 3.14158...)
        if (max(abs(a - b) for a, b in zip(xyz, sj.origin_xyz)) > _MATCH
                or np.max(np.abs(rpy_to_matrix(rpy) - rpy_to_matrix(sj.origin_rpy))) > _MATCH):
            return []
    children = {j.find("child").get("link") for j in joints.values() if j.find("child") is not None}
    roots = [lk.get("name") for lk in root.findall("link") if lk.get("name") not in children]
    frames = {name: i for i, name in enumerate(lk.name for lk in spec.links)}
    if len(roots) == 1:
        frames[roots[0]] = "base"
    out = []
    for lk in root.findall("link"):
        frame = frames.get(lk.get("name"))
        if frame is None:
            continue
        for vis in lk.findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None or not mesh.get("filename"):
                continue
            name = mesh.get("filename").replace("\\", "/").rsplit("/", 1)[-1]
            stem = name.rsplit(".", 1)[0]
            found = next((p for p in (urdf.parent / "meshes" / f"{stem}.stl", urdf.parent / name)
                          if p.suffix.lower() == ".stl" and p.is_file()), None)
            if found is None:
                continue
            o = vis.find("origin")
            mat = vis.find("material")
            color = (0.6, 0.6, 0.6)
            if mat is not None:
                c = mat.find("color")
                color = _floats(c.get("rgba"), 4, 0.6)[:3] if c is not None else materials.get(mat.get("name"), color)
            out.append(Visual(link=lk.get("name"), frame=frame,
                              origin_xyz=_floats(None if o is None else o.get("xyz"), 3, 0.0),
                              origin_rpy=_floats(None if o is None else o.get("rpy"), 3, 0.0),
                              mesh=found, scale=_floats(mesh.get("scale"), 3, 1.0), color=tuple(color)))
    return out


def visual_meshes(spec: ModelSpec, *, urdf: str | Path | None = None) -> list[Visual]:
    """The visuals of ``spec``'s URDF: ``urdf`` if given, else the bundled model file's of the same name (or none)."""
    path = Path(urdf) if urdf is not None else bundled_urdf(spec.name)
    return [] if path is None else urdf_visuals(path, spec)


def _b64(values: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(values).tobytes()).decode("ascii")


def mesh_payload(visuals: list[Visual], *, max_triangles: int = MAX_TRIANGLES, max_bytes: int = MAX_MESH_BYTES) -> dict:
    """The page's ``geometry.meshes``: each visual's triangles, decimated to the budget and quantised.

    Parameters
    ----------
    visuals : list of Visual
    max_triangles : int
        For all meshes together; each gets a share in proportion to its own triangle count.
    max_bytes : int
        Of base64 data for all meshes; over it, no meshes (the simple shapes are drawn).

    Returns
    -------
    dict
        ``{"items": [...], "triangles": int, "bytes": int, "note": str}``; each item has ``frame``,
        ``link``, ``p`` and ``q`` (the origin in its frame, quaternion ``[x, y, z, w]``), ``color``
        (``#rrggbb``), ``offset`` and ``step`` (position = offset + step * int16 value, m),
        ``positions`` (base64 int16, 3 per vertex), ``index`` (base64 uint16 or uint32, 3 per
        triangle), ``index_type`` and ``source_triangles``.  ``items`` is empty when there is no
        mesh or they exceed ``max_bytes`` (the note says which).
    """
    import amv_codegen.replay.kinematics as kinematics

    meshes = []
    for vis in visuals:
        try:
            v, f = read_stl(vis.mesh)
        except (OSError, ValueError):
            continue
        if f.shape[0]:
            meshes.append((vis, v * np.asarray(vis.scale, dtype=float), f))
    if not meshes:
        return {"items": [], "triangles": 0, "bytes": 0, "note": "no visual meshes"}
    total = sum(f.shape[0] for _, _, f in meshes)
    items, size, tris = [], 0, 0
    for vis, v, f in meshes:
        share = max(12, int(max_triangles * f.shape[0] / total)) if total > max_triangles else f.shape[0]
        source = int(f.shape[0])
        v, f = decimate_to(v, f, max_faces=share)
        lo, hi = v.min(axis=0), v.max(axis=0)
        step = np.where(hi > lo, (hi - lo) / 65534.0, 1.0)
        q = np.round((v - lo) / step - 32767.0).astype("<i2")
        itype = "<u2" if v.shape[0] <= 65535 else "<u4"
        item = {
            "frame": vis.frame, "link": vis.link,
            "p": [float(x) for x in vis.origin_xyz],
            "q": kinematics.matrices_to_quaternions(rpy_to_matrix(vis.origin_rpy)[None])[0].tolist(),
            "color": "#" + "".join(f"{int(round(255 * min(max(c, 0.0), 1.0))):02x}" for c in vis.color),
            "offset": (lo + 32767.0 * step).tolist(), "step": step.tolist(),
            "positions": _b64(q), "index": _b64(f.astype(itype)), "index_type": "uint16" if itype == "<u2" else "uint32",
            "source_triangles": source,
        }
        size += len(item["positions"]) + len(item["index"])
        tris += int(f.shape[0])
        items.append(item)
    if size > max_bytes:
        return {"items": [], "triangles": 0, "bytes": 0,
                "note": f"visual meshes left out: {size} bytes over the page's budget of {max_bytes}"}
    return {"items": items, "triangles": tris, "bytes": size,
            "note": f"{len(items)} URDF visual meshes, {tris} triangles ({total} in the bundled files)"}
