"""Pictures of a robot hand in the postures the retargeter gives, beside the human hand (``teleop hands show``).

For each of a set of human gestures (open, fist, pinch, tripod, point, victory, thumb up, spread) the
sheet shows the human hand model's surface in the gesture and the robot hand in the posture
``Retargeter.solve`` gives for it, each from two viewpoints (the palm, obliquely, and the thumb's
side). Both hands are drawn in the human palm's axes (x distal, y radial, z dorsal; the robot's palm
turned by the retargeter's own axis map), each scaled to fill its picture.

The robot's geometry is the URDF's ``<visual>`` geometry as Pinocchio places it
(``pin.buildGeomFromUrdf`` with the config's ``package_dir``), meshes loaded with trimesh and
primitives (box, cylinder, sphere, capsule) made by trimesh. A URDF whose visual meshes cannot be
found falls back to its ``<collision>`` geometry, and one with neither to capsules between the link
frames. Drawing is software only (no OpenGL context, so it runs on a headless machine): the
tracker's z-buffer rasteriser (numba) with flat shading by the view angle, composed with Pillow.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tracker.camera import Intrinsics
from tracker.errors import InputError
from tracker.model.hand_model import N_POSE, HandModel
from tracker.model.raster import rasterize

from .robot_hand import RobotHand

log = logging.getLogger(__name__)

#: the sheet's gestures: name → the posture's key in tracker.model.postures.GESTURES
SHEET_GESTURES = {"open": "open", "fist": "fist", "pinch": "pinch", "tripod": "tripod", "point": "point",
                  "victory": "victory", "thumb up": "thumbs_up", "spread": "spread"}

#: viewpoints in the human palm's axes: (direction from the hand towards the camera, image "up")
VIEWS = {"palm": ((-0.25, 0.35, -1.0), (1.0, 0.0, 0.0)),
         "thumb side": ((0.1, 1.0, -0.45), (1.0, 0.0, 0.0))}

HUMAN_COLOR = (226, 183, 150)
ROBOT_COLORS = ((120, 140, 170), (160, 175, 200), (95, 110, 135), (185, 195, 210))
BACKGROUND = (255, 255, 255)
FOV_DEG = 30.0
FOREARM_CUT_M = 0.02  # the human surface drawn from this far behind the wrist joint


def gesture_postures(names=None) -> dict[str, np.ndarray]:
    """The sheet's gestures as 22 posture angles, from ``tracker.model.postures.GESTURES``, except
    the pinch (``retarget.pinch.human_pinch``: the thumb and index tips 5 mm apart; the tracker's
    "pinch" gesture holds them 36 mm apart) and the tripod (``human_tripod``: the thumb tip 8 mm
    from both the index and middle tips)."""
    from tracker.model.postures import GESTURES

    from .pinch import human_pinch, human_tripod

    out = {}
    for label in names or SHEET_GESTURES:
        key = SHEET_GESTURES.get(label, label)
        if key == "pinch":
            out[label] = human_pinch("index", 0.005)[N_POSE:]
        elif key == "tripod":
            out[label] = human_tripod()[N_POSE:]
        elif key in GESTURES:
            out[label] = np.asarray(GESTURES[key], dtype=float)
        else:
            raise InputError(f"unknown gesture '{label}' (known: {', '.join(SHEET_GESTURES)})")
    return out


# ----------------------------------------------------------------------------- robot geometry
@dataclass
class Part:
    """One rigid piece of the robot's geometry: a triangle mesh in its own frame."""

    vertices: np.ndarray  # (V, 3), metres, mesh scale applied
    faces: np.ndarray  # (F, 3)
    geometry: int  # index into the Pinocchio GeometryModel (placement oMg); -1: capsule fallback
    link: str
    model: int = 0  # which of RobotGeometry's geometry models: 0 visual (or the only one), 1 collision


def _primitive_mesh(geom):
    """A trimesh of a coal primitive (Box, Cylinder, Sphere, Capsule) in its own frame, or None."""
    import trimesh

    kind = type(geom).__name__
    if kind == "Box":
        return trimesh.creation.box(extents=2.0 * np.asarray(geom.halfSide))
    if kind == "Cylinder":
        return trimesh.creation.cylinder(radius=float(geom.radius), height=2.0 * float(geom.halfLength), sections=20)
    if kind == "Sphere":
        return trimesh.creation.icosphere(subdivisions=2, radius=float(geom.radius))
    if kind == "Capsule":
        return trimesh.creation.capsule(height=2.0 * float(geom.halfLength), radius=float(geom.radius), count=[12, 8])
    return None


def _behind_palm(robot: RobotHand) -> set[int]:
    """The joints between the model's root and the palm (a forearm, a wrist): their links are not
    drawn, as the human hand is drawn without its forearm."""
    m = robot.model
    j = m.frames[robot.palm_id].parentJoint
    out = set()
    while j > 0:
        j = m.parents[j]
        out.add(j)
    return out


def _urdf_without_missing_visuals(robot: RobotHand) -> tuple[str | None, set[str]]:
    """The URDF's text with each ``<visual>`` whose mesh cannot be found left out (the other meshes'
    file names made absolute), and the links that lost one; (None, set()) when every mesh is found."""
    import xml.etree.ElementTree as ET

    from .robot_hand import resolve_mesh

    cfg = robot.config
    root = ET.parse(cfg.urdf).getroot()
    dropped = set()
    for link in root.iter("link"):
        for vis in list(link.findall("visual")):
            for m in vis.iter("mesh"):
                fn = m.get("filename", "")
                path = resolve_mesh(fn, cfg.package_dir, cfg.urdf)
                if path is None:
                    log.warning("%s: link %s: visual mesh %s not found (package_dir %s): that link is drawn with "
                                "its collision geometry", cfg.urdf, link.get("name", "?"), fn, cfg.package_dir)
                    link.remove(vis)
                    dropped.add(link.get("name", "?"))
                    break
                m.set("filename", str(path))
    if not dropped:
        return None, set()
    for m in root.iter("mesh"):  # the collision meshes too: the text is loaded from elsewhere
        path = resolve_mesh(m.get("filename", ""), cfg.package_dir, cfg.urdf)
        if path is not None:
            m.set("filename", str(path))
    return ET.tostring(root, encoding="unicode"), dropped


def _load_parts(robot: RobotHand, kind: str, urdf_text: str | None = None,
                links: set[str] | None = None) -> tuple[object, list[Part]]:
    """The URDF's geometry of ``kind`` ("visual" | "collision") through Pinocchio, meshes by trimesh
    (``urdf_text``: the URDF given as text instead of its file; ``links``: only these links').
    Raises when Pinocchio cannot build it (a mesh it cannot find); pieces it cannot read are left out."""
    import tempfile

    import pinocchio as pin
    import trimesh

    gtype = pin.GeometryType.VISUAL if kind == "visual" else pin.GeometryType.COLLISION
    cfg = robot.config
    dirs = [str(cfg.package_dir), str(cfg.urdf.parent)]
    if urdf_text is None:
        gmodel = pin.buildGeomFromUrdf(robot.model, str(cfg.urdf), gtype, package_dirs=dirs)
    else:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / cfg.urdf.name
            path.write_text(urdf_text)
            gmodel = pin.buildGeomFromUrdf(robot.model, str(path), gtype, package_dirs=dirs)
    parts = []
    behind = _behind_palm(robot)
    for i, obj in enumerate(gmodel.geometryObjects):
        if obj.parentJoint in behind:
            continue
        link = robot.model.frames[obj.parentFrame].name if obj.parentFrame < len(robot.model.frames) else obj.name
        if links is not None and link not in links:
            continue
        mesh = None
        path = str(obj.meshPath or "")
        if path and Path(path).is_file():
            try:
                mesh = trimesh.load(path, force="mesh", process=False)
                mesh = trimesh.Trimesh(np.asarray(mesh.vertices) * np.asarray(obj.meshScale), mesh.faces, process=False)
            except Exception as e:  # noqa: BLE001 - trimesh raises many kinds for unreadable files
                log.warning("%s: cannot read mesh %s (%s): left out", cfg.name, path, e)
                mesh = None
        else:
            mesh = _primitive_mesh(obj.geometry)
        if mesh is None or len(mesh.faces) == 0:
            continue
        parts.append(Part(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int64), i, link,
                          0 if kind == "visual" else 1))
    return gmodel, parts


class RobotGeometry:
    """A robot hand's surface, posed by Pinocchio: visual geometry, link by link its collision
    geometry where a visual mesh is missing (or for every link, without visual geometry), else
    capsules between the link frames (``source`` says which: visual | visual+collision | collision |
    capsules)."""

    def __init__(self, robot: RobotHand) -> None:
        import pinocchio as pin

        self.pin = pin
        self.robot = robot
        self.data = robot.model.createData()  # its own: the retargeter's data stays the retargeter's
        self.gmodels: list = [None, None]  # visual, collision
        self.gdatas: list = [None, None]
        self.parts: list[Part] = []
        self.source = "capsules"
        try:
            text, dropped = _urdf_without_missing_visuals(robot)
        except Exception as e:  # noqa: BLE001 - an unreadable URDF text: Pinocchio's own loading below
            log.warning("%s: cannot look for missing meshes (%s)", robot.config.urdf, e)
            text, dropped = None, set()
        for k, kind in enumerate(("visual", "collision")):
            only = None
            if kind == "collision" and self.parts:
                if not dropped:
                    break
                only = dropped  # links whose visual meshes are missing
            try:
                gmodel, parts = _load_parts(robot, kind, text, only)
            except Exception as e:  # noqa: BLE001 - Pinocchio raises plain errors for missing meshes
                log.warning("%s: no %s geometry (%s)", robot.config.urdf, kind, str(e).splitlines()[0] if str(e) else e)
                continue
            if parts:
                self.gmodels[k], self.gdatas[k] = gmodel, pin.GeometryData(gmodel)
                self.source = kind if not self.parts else "visual+collision"
                self.parts += parts
        if self.source == "capsules":
            log.warning("%s: drawn as capsules between its link frames (no visual or collision geometry found)",
                        robot.config.urdf)
        self._segments = self._capsule_segments() if self.source == "capsules" else []
        self._capsule_triangles: int | None = None

    @property
    def triangles(self) -> int:
        """The triangles drawn (for capsules: those of the capsules in the hand's safe posture)."""
        if self.source == "capsules":
            if self._capsule_triangles is None:
                self._capsule_triangles = int(len(self.posed(self.robot.safe)[1]))
            return self._capsule_triangles
        return int(sum(len(p.faces) for p in self.parts))

    def _capsule_segments(self) -> list[tuple[int, int]]:
        """Pairs of frames (Pinocchio frame ids) between which a capsule is drawn: each joint's
        frame to its parent joint's, and each frame that lies away from its joint (fingertips)."""
        m = self.robot.model
        joint_frame = {}
        for fid, fr in enumerate(m.frames):
            if fr.type == self.pin.FrameType.JOINT:
                joint_frame[fr.parentJoint] = fid
        segs = []
        for j in range(1, m.njoints):
            p = m.parents[j]
            if p > 0 and j in joint_frame and p in joint_frame:
                segs.append((joint_frame[p], joint_frame[j]))
        for fid, fr in enumerate(m.frames):
            if fr.type in (self.pin.FrameType.BODY, self.pin.FrameType.OP_FRAME, self.pin.FrameType.FIXED_JOINT) \
                    and fr.parentJoint in joint_frame and np.linalg.norm(fr.placement.translation) > 2e-3:
                segs.append((joint_frame[fr.parentJoint], fid))
        return sorted(set(segs))

    def posed(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(vertices (V, 3) in the robot palm frame, faces (F, 3), part label per face) at actuated q."""
        pin = self.pin
        m = self.robot.model
        qf = self.robot.full(np.asarray(q, dtype=float))
        pin.framesForwardKinematics(m, self.data, qf)
        palm = self.data.oMf[self.robot.palm_id].homogeneous
        inv = np.linalg.inv(palm)
        if self.source == "capsules":
            return self._posed_capsules(inv)
        for gm, gd in zip(self.gmodels, self.gdatas):
            if gm is not None:
                pin.updateGeometryPlacements(m, self.data, gm, gd)
        V, F, L = [], [], []
        n = 0
        for k, p in enumerate(self.parts):
            T = inv @ self.gdatas[p.model].oMg[p.geometry].homogeneous
            V.append(p.vertices @ T[:3, :3].T + T[:3, 3])
            F.append(p.faces + n)
            L.append(np.full(len(p.faces), k, dtype=np.int16))
            n += len(p.vertices)
        return np.concatenate(V), np.concatenate(F), np.concatenate(L)

    def _posed_capsules(self, inv: np.ndarray):
        import trimesh

        pts = {fid: inv[:3, :3] @ self.data.oMf[fid].translation + inv[:3, 3] for s in self._segments for fid in s}
        lengths = [np.linalg.norm(pts[a] - pts[b]) for a, b in self._segments]
        r = float(np.clip(0.15 * np.median(lengths), 0.003, 0.012)) if lengths else 0.005
        V, F, L = [], [], []
        n = 0
        for k, ((a, b), length) in enumerate(zip(self._segments, lengths)):
            if length < 1e-4:
                continue
            c = trimesh.creation.capsule(height=length, radius=r, count=[10, 6])
            z = (pts[b] - pts[a]) / length
            T = trimesh.geometry.align_vectors([0, 0, 1], z)
            T[:3, 3] = 0.5 * (pts[a] + pts[b])
            V.append(np.asarray(c.vertices) @ T[:3, :3].T + T[:3, 3])
            F.append(np.asarray(c.faces) + n)
            L.append(np.full(len(c.faces), k, dtype=np.int16))
            n += len(c.vertices)
        if not V:
            raise InputError(f"{self.robot.config.path}: the hand has no geometry and no link frames to draw")
        return np.concatenate(V), np.concatenate(F), np.concatenate(L)


# ----------------------------------------------------------------------------- drawing
def _look_at(direction, up) -> np.ndarray:
    """Rotation (3, 3) whose rows are the camera's x (right), y (down), z (forward) axes."""
    d = np.asarray(direction, dtype=float)
    d /= np.linalg.norm(d)
    z = -d
    u = np.asarray(up, dtype=float)
    x = np.cross(z, u)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


@dataclass
class Framing:
    """Where a hand's pictures look: the centre and radius of its surface over all gestures."""

    center: np.ndarray
    radius: float

    @staticmethod
    def of(vertex_sets) -> "Framing":
        lo = np.min([v.min(axis=0) for v in vertex_sets], axis=0)
        hi = np.max([v.max(axis=0) for v in vertex_sets], axis=0)
        c = 0.5 * (lo + hi)
        r = max(float(np.max([np.linalg.norm(v - c, axis=1).max() for v in vertex_sets])), 1e-3)
        return Framing(c, r)


def render_view(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, colors, framing: Framing, view: str,
                size: int) -> tuple[np.ndarray, float]:
    """One picture (size, size, 3) uint8 of the triangles and the fraction of its pixels they cover."""
    direction, up = VIEWS[view]
    Rc = _look_at(direction, up)
    half = np.radians(FOV_DEG) / 2
    dist = framing.radius / np.sin(half) * 1.02
    eye = framing.center + dist * np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    cam = (vertices - eye) @ Rc.T
    f = (size / 2) / np.tan(half)
    intr = Intrinsics(size, size, f, f, (size - 1) / 2, (size - 1) / 2)
    depth, lab, cos = rasterize(cam, faces, labels, intr, near=1e-3)
    hit = lab >= 0
    img = np.empty((size, size, 3), dtype=np.float64)
    img[:] = BACKGROUND
    pal = np.asarray(colors, dtype=np.float64)
    shade = 0.3 + 0.7 * cos[hit]
    img[hit] = pal[lab[hit] % len(pal)] * shade[:, None]
    return np.clip(img, 0, 255).astype(np.uint8), float(hit.mean())


@dataclass
class SheetResult:
    """What ``hand_sheet`` wrote and measured."""

    path: Path
    hand: str
    geometry: str  # visual | collision | capsules
    triangles: int
    gestures: list
    views: list
    coverage: dict = field(default_factory=dict)  # gesture → view → {"human": f, "robot": f}
    robot_q: dict = field(default_factory=dict)  # gesture → actuated joint positions (rad)
    cells: dict = field(default_factory=dict)  # (gesture, view, "human" | "robot") → (x, y, size) in the PNG
    render_s: float = 0.0
    total_s: float = 0.0
    bytes: int = 0

    def to_json(self) -> dict:
        return {"sheet": str(self.path), "hand": self.hand, "geometry": self.geometry, "triangles": self.triangles,
                "gestures": self.gestures, "views": self.views, "png_kb": round(self.bytes / 1024, 1),
                "render_s": round(self.render_s, 3), "total_s": round(self.total_s, 3),
                "min_robot_coverage": round(min(c["robot"] for g in self.coverage.values() for c in g.values()), 4),
                "min_human_coverage": round(min(c["human"] for g in self.coverage.values() for c in g.values()), 4),
                "coverage": {g: {v: {k: round(x, 4) for k, x in c.items()} for v, c in d.items()}
                             for g, d in self.coverage.items()}}


def _human_surfaces(human: HandModel, postures: dict) -> dict:
    """Per gesture: the human surface (vertices in the palm's axes, faces)."""
    from tracker.model.hand_mesh import build_hand_mesh

    mesh = build_hand_mesh(human)
    faces = mesh.faces_oriented
    out = {}
    for name, post in postures.items():
        theta = np.zeros(N_POSE + len(post))
        theta[N_POSE:] = post
        pose = human.forward(human.clamp(theta))
        palm = pose.frames[1]
        v = (mesh.skinned(pose) - palm[:3, 3]) @ palm[:3, :3]
        # the forearm beyond the wrist is left out: the robot hands end at their palm or wrist
        out[name] = (v, faces[v[faces].mean(axis=1)[:, 0] > -FOREARM_CUT_M])
    return out


def hand_sheet(config, out_dir: str | Path, size: int = 200, gestures=None, retargeter=None, cache: bool = True,
               name: str | None = None, palette_colors: int = 0) -> SheetResult:
    """Render the sheet of ``config`` (a hand YAML or RobotHandConfig) to ``out_dir/NAME.png``.

    ``size``: pixels per picture; ``retargeter``: one already made for the hand (else one is made,
    with its synergy-map cache when ``cache``); ``palette_colors``: > 0 stores the PNG with that
    many colours (smaller files, for docs/)."""
    from PIL import Image, ImageDraw, ImageFont

    from .retargeter import Retargeter

    t_all = time.perf_counter()
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out: cannot create '{out_dir}': {e.strerror}") from e
    rt = retargeter or Retargeter(config, method="synergy", cache=cache)
    robot = rt.robot
    postures = gesture_postures(gestures)
    geo = RobotGeometry(robot)
    R_map = np.asarray(rt.targets.R, dtype=float)  # columns: the human palm's axes in the robot palm frame

    humans = _human_surfaces(rt.human, postures)
    robots, qs = {}, {}
    for g, post in postures.items():
        theta = np.zeros(N_POSE + len(post))
        theta[N_POSE:] = post
        rt.reset()
        q, _ = rt.solve(theta)
        qs[g] = [round(float(x), 4) for x in q]
        V, F, L = geo.posed(q)
        robots[g] = (V @ R_map, F, L)  # into the human palm's axes
    frame_h = Framing.of([v for v, _ in humans.values()])
    frame_r = Framing.of([v for v, _, _ in robots.values()])

    views = list(VIEWS)
    label_w, head_h, pad = max(size // 2, 70), 28, 4
    cols = 2 * len(views)
    W = label_w + cols * (size + pad)
    H = head_h + len(postures) * (size + pad)
    sheet = Image.new("RGB", (W, H), BACKGROUND)
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default(size=11)
    for k, view in enumerate(views):
        for j, who in enumerate(("human", robot.name)):
            x = label_w + (2 * k + j) * (size + pad)
            draw.text((x + 4, 2), f"{who}", fill=(0, 0, 0), font=font)
            draw.text((x + 4, 14), f"{view}", fill=(90, 90, 90), font=font)
    result = SheetResult(out_dir / f"{name or robot.name}.png", robot.name, geo.source, geo.triangles,
                         list(postures), views)
    t_render = 0.0
    skin = [HUMAN_COLOR]
    for i, g in enumerate(postures):
        y = head_h + i * (size + pad)
        draw.text((6, y + size // 2 - 6), g, fill=(0, 0, 0), font=font)
        result.coverage[g] = {}
        for k, view in enumerate(views):
            t = time.perf_counter()
            vh, fh = humans[g]
            img_h, cov_h = render_view(vh, fh, np.zeros(len(fh), dtype=np.int16), skin, frame_h, view, size)
            vr, fr, lr = robots[g]
            img_r, cov_r = render_view(vr, fr, lr, ROBOT_COLORS, frame_r, view, size)
            t_render += time.perf_counter() - t
            for j, (who, img) in enumerate((("human", img_h), ("robot", img_r))):
                x = label_w + (2 * k + j) * (size + pad)
                sheet.paste(Image.fromarray(img), (x, y))
                result.cells[(g, view, who)] = (x, y, size)
            result.coverage[g][view] = {"human": cov_h, "robot": cov_r}
    result.robot_q = qs
    if palette_colors > 0:
        sheet = sheet.quantize(colors=palette_colors, method=Image.Quantize.MEDIANCUT)
    try:
        sheet.save(result.path, optimize=True)
    except OSError as e:
        raise InputError(f"cannot write '{result.path}': {e.strerror}") from e
    result.bytes = result.path.stat().st_size
    result.render_s = t_render
    result.total_s = time.perf_counter() - t_all
    log.info("%s: sheet of %d gestures x %d views (%s geometry, %d triangles) in %.2f s: %s", robot.name,
             len(postures), len(views), geo.source, geo.triangles, result.total_s, result.path)
    return result
