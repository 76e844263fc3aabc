"""Scenes for the embedded simulator: triangle meshes in the project world (z-up, metres).

``load_scene(spec, up_axis=None)`` accepts

* a mesh file ``.ply`` / ``.obj`` / ``.glb`` / ``.gltf`` with vertex colours or UV textures, in any up-axis
  (``up_axis`` = ``"z"``, ``"y"``, ``"x"``, ``"-z"``, ...; ``None`` or ``"auto"`` detects it: the axis of the
  smallest extent is vertical (rooms are wider than tall); its sign puts below the side with more flat area at
  intermediate heights (seats, desks, beds stand on the floor). Habitat ``.glb`` files are y-up: pass ``"y"`` when
  in doubt; the detected axis is recorded in ``scene.meta["up_axis"]``.
* ``builtin:apartment-SEED`` (or ``builtin:apartment``, seed 0): a procedural multi-room apartment.

UV convention inside a :class:`Scene`: ``u`` runs along image columns, ``v`` along image rows from the top
(``texel = (v * H, u * W)``), both wrap (repeat).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.errors import ConfigError, DataError, Hint, SceneError

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
UP_AXES = ("z", "y", "x", "-z", "-y", "-x")


@dataclass
class Scene:
    """A triangle mesh with colours. ``vertices (N, 3)`` float64 world (z-up); ``triangles (M, 3)`` int64.

    Colour comes from ``triangle_uvs (M, 3, 2)`` + ``triangle_material (M,)`` + ``textures`` (list of HxWx3 uint8)
    when present, else from ``vertex_colors (N, 3)`` float32 in [0, 1], else a flat grey.
    """

    name: str
    vertices: np.ndarray
    triangles: np.ndarray
    vertex_colors: Optional[np.ndarray] = None
    triangle_uvs: Optional[np.ndarray] = None
    triangle_material: Optional[np.ndarray] = None
    textures: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)
    _raycaster: object = field(default=None, repr=False, compare=False)
    _face_normals: Optional[np.ndarray] = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.triangles = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise SceneError("mesh has no vertices", self.name, "a triangle mesh with vertices and faces")
        if len(self.triangles) == 0:
            raise SceneError("mesh has no faces", self.name, "a triangle mesh (point clouds cannot be rendered)")
        if not np.all(np.isfinite(self.vertices)):
            raise SceneError("mesh vertices hold NaN or infinite values", self.name, "finite coordinates")
        if self.triangles.min() < 0 or self.triangles.max() >= len(self.vertices):
            raise SceneError("mesh faces index missing vertices", self.name, "indices < the vertex count")
        if self.vertex_colors is not None:
            vc = np.asarray(self.vertex_colors, dtype=np.float32)
            if vc.shape != self.vertices.shape:
                vc = None
            self.vertex_colors = vc
        if self.triangle_uvs is not None and self.textures:
            self.triangle_uvs = np.asarray(self.triangle_uvs, dtype=np.float32).reshape(-1, 3, 2)
            if self.triangle_material is None:
                self.triangle_material = np.zeros(len(self.triangles), dtype=np.int32)
            self.triangle_material = np.asarray(self.triangle_material, dtype=np.int32).reshape(-1)
            if len(self.triangle_uvs) != len(self.triangles) or len(self.triangle_material) != len(self.triangles):
                self.triangle_uvs, self.triangle_material, self.textures = None, None, []
        else:
            self.triangle_uvs, self.triangle_material, self.textures = None, None, []

    # ------------------------------------------------------------------ properties
    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(min (3,), max (3,))`` of the vertices."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    @property
    def has_texture(self) -> bool:
        return self.triangle_uvs is not None and bool(self.textures)

    @property
    def face_normals(self) -> np.ndarray:
        """``(M, 3)`` unit normals (zero for degenerate faces)."""
        if self._face_normals is None:
            v = self.vertices[self.triangles]
            n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
            ln = np.linalg.norm(n, axis=1, keepdims=True)
            self._face_normals = np.where(ln > 0, n / np.maximum(ln, 1e-300), 0.0)
        return self._face_normals

    @property
    def face_areas(self) -> np.ndarray:
        v = self.vertices[self.triangles]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    @property
    def raycaster(self):
        """The Open3D ``RaycastingScene`` of this mesh (built on first use)."""
        if self._raycaster is None:
            import open3d as o3d

            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(self.vertices.astype(np.float32), self.triangles.astype(np.uint32))
            self._raycaster = rc
        return self._raycaster

    def to_dict(self) -> dict:
        lo, hi = self.bounds
        return {"name": self.name, "vertices": int(len(self.vertices)), "faces": int(len(self.triangles)),
                "colour": "texture" if self.has_texture else ("vertex" if self.vertex_colors is not None else "none"),
                "bounds_min": lo.tolist(), "bounds_max": hi.tolist(), "up_axis": self.meta.get("up_axis", "z")}


# ---------------------------------------------------------------------- up axis
def up_rotation(axis: str) -> np.ndarray:
    """Rotation taking the file's ``axis`` (e.g. ``"y"``: y-up) onto the project's +z (right-handed, proper)."""
    if axis not in UP_AXES:
        raise ConfigError(f"up axis '{axis}'", "up_axis", f"one of {', '.join(UP_AXES)} or auto", hint=Hint("up_axis"))
    R = {"z": np.eye(3),
         "-z": np.diag([1.0, -1.0, -1.0]),
         "y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),    # y -> z, z -> -y (Habitat/OpenGL y-up)
         "-y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
         "x": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),
         "-x": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])}[axis]
    return R


def detect_up_axis(vertices: np.ndarray, triangles: np.ndarray) -> str:
    """Guess the up axis of a mesh: the axis of smallest extent (near ties: the most flat area, |n . axis| > 0.95);
    its sign puts below the side with more flat area at intermediate heights (seats, desks, beds stand on the
    floor; little hangs under a ceiling). On a tie the face winding decides (normals pointing into the room)."""
    v = vertices[triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area = 0.5 * np.linalg.norm(n, axis=1)
    nn = n / np.maximum(2 * area, 1e-300)[:, None]
    flat_area = np.array([area[np.abs(nn[:, k]) > 0.95].sum() for k in range(3)])
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    # buildings are wider than tall: the smallest extent is vertical; near ties (< 10 %) go to the axis with the
    # most flat area (floor and ceiling), then to z
    cand = [k for k in range(3) if extent[k] <= 1.1 * extent.min()]
    k = max(cand, key=lambda a: (flat_area[a], a == 2))
    flat = np.abs(nn[:, k]) > 0.95
    c = v[:, :, k].mean(axis=1)
    lo, span = c.min(), max(c.max() - c.min(), 1e-12)
    r = (c - lo) / span
    below = float(area[flat & (r > 0.1) & (r < 0.45)].sum())  # seats, desks, beds (not the floor itself)
    above = float(area[flat & (r > 0.55) & (r < 0.9)].sum())  # under a ceiling there is little
    if abs(below - above) > 0.2 * max(below + above, 1e-12):
        positive = below > above
    else:  # a closed box: trust the winding (normals into the room: floor faces up)
        up = float(area[flat & (nn[:, k] > 0)].sum())
        positive = up >= float(area[flat].sum()) - up
    name = "xyz"[k]
    return name if positive else "-" + name


# ---------------------------------------------------------------------- loaders
def load_scene(spec, up_axis: Optional[str] = None) -> Scene:
    """A :class:`Scene` from a mesh path or ``builtin:apartment-SEED`` (see the module docstring)."""
    text = str(spec)
    if text.startswith("builtin:"):
        return _load_builtin(text)
    path = Path(text)
    if not path.exists():
        raise DataError("scene not found", text, f"a mesh file ({', '.join(MESH_SUFFIXES)}) or builtin:apartment-SEED")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise DataError(f"scene file type '{path.suffix}' is not supported", text,
                        f"a mesh file ({', '.join(MESH_SUFFIXES)}) or builtin:apartment-SEED")
    return _load_mesh(path, up_axis)


def _load_builtin(text: str) -> Scene:
    m = re.fullmatch(r"builtin:apartment(?:-(\d+))?", text)
    if not m:
        raise ConfigError(f"unknown built-in scene '{text}'", "SCENE", "builtin:apartment-SEED (SEED an integer >= 0)")
    seed = int(m.group(1) or 0)
    from iglnav_geo.sim.apartment import build_apartment

    d = build_apartment(seed)
    return Scene(name=f"builtin:apartment-{seed}", vertices=d["vertices"], triangles=d["triangles"],
                 triangle_uvs=d["triangle_uvs"], triangle_material=d["triangle_material"], textures=d["textures"],
                 meta={**d["meta"], "up_axis": "z", "source": "builtin", "seed": seed})


def _load_mesh(path: Path, up_axis: Optional[str]) -> Scene:
    import open3d as o3d

    if path.suffix.lower() == ".ply":
        _check_ply_has_faces(path)
    mesh = o3d.io.read_triangle_mesh(str(path), enable_post_processing=True, print_progress=False)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.triangles, dtype=np.int64)
    if len(V) == 0:
        raise SceneError("mesh could not be read or has no vertices", str(path), "a triangle mesh file")
    if len(F) == 0:
        raise SceneError("mesh has no faces", str(path), "a triangle mesh (point clouds cannot be rendered)")
    vc = np.asarray(mesh.vertex_colors, dtype=np.float32) if mesh.has_vertex_colors() else None
    uvs = mats = None
    texs: list = []
    if mesh.has_triangle_uvs() and len(mesh.textures) > 0:
        texs = [_texture_u8(np.asarray(t)) for t in mesh.textures]
        if all(t is not None for t in texs) and len(texs) > 0:
            uvs = np.asarray(mesh.triangle_uvs, dtype=np.float32).reshape(-1, 3, 2)
            mats = (np.asarray(mesh.triangle_material_ids, dtype=np.int32)
                    if mesh.has_triangle_material_ids() else np.zeros(len(F), np.int32))
            mats = np.clip(mats, 0, len(texs) - 1)
        else:
            texs = []
    axis = up_axis if up_axis not in (None, "auto") else detect_up_axis(V, F)
    R = up_rotation(axis)
    V = V @ R.T
    return Scene(name=str(path), vertices=V, triangles=F, vertex_colors=vc, triangle_uvs=uvs,
                 triangle_material=mats, textures=texs,
                 meta={"up_axis": axis, "up_axis_detected": up_axis in (None, "auto"), "source": str(path)})


def _texture_u8(img: np.ndarray) -> Optional[np.ndarray]:
    if img.size == 0:
        return None
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    if img.dtype != np.uint8:
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


def _check_ply_has_faces(path: Path) -> None:
    """Fail with a clear message on a PLY without a face element (Open3D would read it silently as empty)."""
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError as e:
        raise DataError(f"cannot read mesh ({e.strerror})", str(path), "a readable PLY file") from None
    if not head.startswith(b"ply"):
        raise DataError("file is not a PLY file", str(path), "a header starting with 'ply'")
    end = head.find(b"end_header")
    header = head[:end if end >= 0 else len(head)].decode("ascii", errors="replace")
    faces = re.search(r"element\s+face\s+(\d+)", header)
    if faces is None or int(faces.group(1)) == 0:
        raise SceneError("mesh has no faces", str(path), "a triangle mesh (point clouds cannot be rendered)")
