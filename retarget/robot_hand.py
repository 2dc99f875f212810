"""A robot hand from its YAML config: the URDF through Pinocchio, its limits, fingertips and mimic joints.

Config (one file per hand, see docs/adding-a-robot-hand.md)::

    name: allegro_right
    urdf: ../../../shared/data/urdf/allegro_hand/allegro_hand_right.urdf   # relative to this file, or absolute
    package_dir: ../../../shared/data/urdf/allegro_hand                     # optional: where meshes are looked up
                                          #   (default: the URDF's folder; see mesh_files)
    palm_frame: palm                      # the frame targets are expressed in
    fingers:                              # robot finger -> its tip frame and the human finger driving it
      thumb: {tip_frame: link_15.0_tip, human: thumb}
      index: {tip_frame: link_3.0_tip, human: index}
    scale: auto                           # robot/human size ratio, or a number
    hand_axes: auto                       # or {distal: [x,y,z], radial: [x,y,z]} in the palm frame
                                          #   (+ optional dorsal: [x,y,z]; default: from the fingers' flexion)
    joint_overrides: {joint_0.0: {lower: -0.4, upper: 0.4}}   # optional, within the URDF's limits
    safe_posture: {joint_1.0: 0.2}        # optional, radians; default: the middle of each range
    refine_iterations: 2                  # optional: fingertip IK iterations after the synergy map
    self_collision: false                 # optional: keep the fingers apart in the solve (slower)
    driver: {type: dynamixel, ...}        # optional: the robot side's driver (teleop.drivers); default sim

Mimic joints (``<mimic joint= multiplier= offset=>`` in the URDF) are not commanded: q_full =
expand(q_actuated), and Jacobians are reduced to the actuated joints by the chain rule.
"""
from __future__ import annotations

import hashlib
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from tracker.errors import InputError, load_yaml_mapping
from tracker.model.hand_model import FINGERS

log = logging.getLogger(__name__)

CONFIG_KEYS = {"name", "urdf", "package_dir", "palm_frame", "fingers", "scale", "hand_axes", "joint_overrides",
               "safe_posture", "description", "refine_iterations", "driver", "self_collision"}
FINGER_KEYS = {"tip_frame", "human"}


@dataclass
class RobotHandConfig:
    path: Path
    name: str
    urdf: Path
    package_dir: Path
    palm_frame: str
    fingers: dict  # robot finger name -> (tip frame, human finger)
    scale: float | None = None  # None: automatic
    hand_axes: dict | None = None
    joint_overrides: dict = field(default_factory=dict)
    safe_posture: dict = field(default_factory=dict)
    refine_iterations: int = 2  # fingertip IK iterations after the synergy map
    driver: dict = field(default_factory=dict)  # the robot side's driver (teleop.drivers); {}: simulated
    self_collision: bool = False  # keep the fingers apart in the solve (capsules; retarget.collision)

    @staticmethod
    def load(path: str | Path) -> "RobotHandConfig":
        path = Path(path)
        doc = load_yaml_mapping(path, "robot hand config", CONFIG_KEYS)
        for key in ("urdf", "palm_frame", "fingers"):
            if key not in doc:
                raise InputError(f"{path}: missing key '{key}'")

        def resolve(p) -> Path:
            q = Path(str(p))
            return q if q.is_absolute() else (path.parent / q).resolve()

        urdf = resolve(doc["urdf"])
        if not urdf.is_file():
            raise InputError(f"{path}: field 'urdf': file not found: {urdf}")
        pkg = resolve(doc["package_dir"]) if doc.get("package_dir") else urdf.parent
        fingers_doc = doc["fingers"]
        if not isinstance(fingers_doc, dict) or not fingers_doc:
            raise InputError(f"{path}: field 'fingers' must map robot finger names to {{tip_frame, human}}")
        if not 2 <= len(fingers_doc) <= 5:
            raise InputError(f"{path}: field 'fingers': a robot hand has 2 to 5 fingers, got {len(fingers_doc)}")
        fingers, used = {}, {}
        for fname, spec in fingers_doc.items():
            if not isinstance(spec, dict):
                raise InputError(f"{path}: fingers.{fname} must be a mapping with tip_frame and human")
            bad = sorted(set(spec) - FINGER_KEYS)
            if bad:
                raise InputError(f"{path}: fingers.{fname}: unknown key(s) {bad} (known: {sorted(FINGER_KEYS)})")
            for k in FINGER_KEYS:
                if k not in spec:
                    raise InputError(f"{path}: fingers.{fname}: missing key '{k}'")
            human = spec["human"]
            if human not in FINGERS:
                raise InputError(f"{path}: fingers.{fname}.human must be one of {FINGERS}, got {human!r}")
            if human in used:
                raise InputError(f"{path}: fingers.{fname}.human: human finger '{human}' is mapped twice "
                                 f"(also by fingers.{used[human]})")
            used[human] = fname
            fingers[str(fname)] = (str(spec["tip_frame"]), human)
        scale = doc.get("scale", "auto")
        if scale == "auto" or scale is None:
            scale = None
        elif isinstance(scale, bool) or not isinstance(scale, (int, float)) or not scale > 0:
            raise InputError(f"{path}: field 'scale' must be 'auto' or a positive number, got {scale!r}")
        axes = doc.get("hand_axes", "auto")
        if axes == "auto" or axes is None:
            axes = None
        elif not (isinstance(axes, dict) and {"distal", "radial"} <= set(axes) <= {"distal", "radial", "dorsal"}):
            raise InputError(f"{path}: field 'hand_axes' must be 'auto' or {{distal: [x,y,z], radial: [x,y,z]}} "
                             "(optionally dorsal: [x,y,z])")
        else:
            for k, v in axes.items():
                try:
                    a = np.asarray(v, dtype=float)
                except (TypeError, ValueError):
                    a = np.zeros(0)
                if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
                    raise InputError(f"{path}: field 'hand_axes.{k}' must be a non-zero vector [x, y, z], got {v!r}")
            normal = np.cross(np.asarray(axes["distal"], float), np.asarray(axes["radial"], float))
            if np.linalg.norm(normal) < 1e-6:
                raise InputError(f"{path}: field 'hand_axes': distal and radial must not be parallel")
            if "dorsal" in axes:
                dorsal = np.asarray(axes["dorsal"], float)
                # it only tells which side of the palm plane the back is (a right or a left hand)
                if abs(dorsal @ normal) / (np.linalg.norm(dorsal) * np.linalg.norm(normal)) < 0.3:
                    raise InputError(f"{path}: field 'hand_axes.dorsal' {list(axes['dorsal'])} lies (nearly) in the "
                                     "palm's plane of distal and radial: it must point out of the palm, to its back")
        overrides = doc.get("joint_overrides") or {}
        if not isinstance(overrides, dict):
            raise InputError(f"{path}: field 'joint_overrides' must map joint names to {{lower, upper}}")
        safe = doc.get("safe_posture") or {}
        if not isinstance(safe, dict):
            raise InputError(f"{path}: field 'safe_posture' must map joint names to radians")
        refine = doc.get("refine_iterations", 2)
        if isinstance(refine, bool) or not isinstance(refine, int) or not 0 <= refine <= 20:
            raise InputError(f"{path}: field 'refine_iterations' must be an integer 0..20, got {refine!r}")
        driver = doc.get("driver") or {}
        if not isinstance(driver, dict):
            raise InputError(f"{path}: field 'driver' must be a mapping with a 'type' (sim, dynamixel, modbus)")
        coll = doc.get("self_collision", False)
        if not isinstance(coll, bool):
            raise InputError(f"{path}: field 'self_collision' must be true or false, got {coll!r}")
        return RobotHandConfig(path, str(doc.get("name", path.stem)), urdf, pkg, str(doc["palm_frame"]), fingers,
                               None if scale is None else float(scale), axes, overrides, safe, refine, driver, coll)

    def digest(self) -> str:
        """Changes whenever the config or the URDF changes (cache invalidation)."""
        h = hashlib.sha1(self.path.read_bytes())
        h.update(self.urdf.read_bytes())
        return h.hexdigest()[:16]


class MeshFile(NamedTuple):
    """A mesh that the URDF's ``<visual>`` or ``<collision>`` geometry names, and where it lies."""

    link: str
    kind: str  # "visual" | "collision"
    filename: str  # as written in the URDF
    path: Path | None  # resolved under package_dir (None: not found)


def resolve_mesh(filename: str, package_dir: Path, urdf: Path) -> Path | None:
    """Where a URDF mesh file name lies: ``package://PKG/rest`` under ``package_dir`` (as the package
    itself or as the folder holding PKG), a relative name under ``package_dir`` or the URDF's folder."""
    if filename.startswith("file://"):
        cands = [Path(filename[len("file://"):])]
    elif filename.startswith("package://"):
        pkg, _, rest = filename[len("package://"):].partition("/")
        cands = [package_dir / rest, package_dir / pkg / rest, package_dir.parent / pkg / rest]
    else:
        q = Path(filename)
        cands = [q] if q.is_absolute() else [package_dir / q, urdf.parent / q]
    return next((c.resolve() for c in cands if c.is_file()), None)


def mesh_files(config: "RobotHandConfig") -> list[MeshFile]:
    """Every mesh of the URDF's links, resolved against the config's ``package_dir``."""
    root = ET.parse(config.urdf).getroot()
    out = []
    for link in root.iter("link"):
        for kind in ("visual", "collision"):
            for g in link.iter(kind):
                for m in g.iter("mesh"):
                    fn = m.get("filename", "")
                    out.append(MeshFile(link.get("name", "?"), kind, fn, resolve_mesh(fn, config.package_dir,
                                                                                     config.urdf)))
    return out


def _parse_mimic(urdf: Path) -> dict[str, tuple[str, float, float]]:
    try:
        root = ET.parse(urdf).getroot()
    except ET.ParseError as e:
        raise InputError(f"{urdf}: the URDF does not parse as XML ({e})") from e
    out = {}
    for j in root.iter("joint"):
        m = j.find("mimic")
        if m is not None:
            out[j.get("name")] = (m.get("joint"), float(m.get("multiplier", 1.0)), float(m.get("offset", 0.0)))
    return out


class RobotHand:
    """The Pinocchio model of a robot hand with its actuated joints, limits and fingertips."""

    def __init__(self, config: RobotHandConfig) -> None:
        import pinocchio as pin

        self.pin = pin
        self.config = config
        mimic = _parse_mimic(config.urdf)
        try:
            self.model = pin.buildModelFromUrdf(str(config.urdf))
        except Exception as e:  # noqa: BLE001 - Pinocchio raises plain errors for bad URDFs
            raise InputError(f"{config.path}: field 'urdf': Pinocchio cannot load {config.urdf}: {e}") from e
        self.data = self.model.createData()
        m = self.model
        multi = [m.names[i] for i in range(1, m.njoints) if m.joints[i].nq != 1]
        if multi:
            raise InputError(f"{config.urdf}: joint(s) {', '.join(multi)} take more than one coordinate (continuous, "
                             f"planar or floating): only 1-DoF (revolute/prismatic) joints are supported")
        self.joint_names = [m.names[i] for i in range(1, m.njoints)]  # q order
        for jn, (src, _, _) in mimic.items():
            if jn in self.joint_names and src not in self.joint_names:
                raise InputError(f"{config.urdf}: joint '{jn}' mimics unknown joint '{src}'")
        self.mimic = {jn: v for jn, v in mimic.items() if jn in self.joint_names}
        self.actuated = [j for j in self.joint_names if j not in self.mimic]
        idx = {j: i for i, j in enumerate(self.joint_names)}
        na, nf = len(self.actuated), len(self.joint_names)
        # q_full = E q_act + c  (mimic: q_j = multiplier * q_src + offset)
        self.E = np.zeros((nf, na))
        self.c = np.zeros(nf)
        for a, j in enumerate(self.actuated):
            self.E[idx[j], a] = 1.0
        for j, (src, mult, off) in self.mimic.items():
            self.E[idx[j], self.actuated.index(src)] = mult
            self.c[idx[j]] = off
        lo = m.lowerPositionLimit.copy()
        hi = m.upperPositionLimit.copy()
        for jn, lim in config.joint_overrides.items():
            if jn not in self.actuated:
                raise InputError(f"{config.path}: joint_overrides.{jn}: no such actuated joint (known: {self.actuated})")
            if not isinstance(lim, dict) or not set(lim) <= {"lower", "upper"}:
                raise InputError(f"{config.path}: joint_overrides.{jn} must be {{lower, upper}}")
            lo[idx[jn]] = max(lo[idx[jn]], float(lim.get("lower", lo[idx[jn]])))
            hi[idx[jn]] = min(hi[idx[jn]], float(lim.get("upper", hi[idx[jn]])))
            if lo[idx[jn]] > hi[idx[jn]]:
                raise InputError(f"{config.path}: joint_overrides.{jn}: lower > upper after the URDF's limits")
        self.lower = np.array([lo[idx[j]] for j in self.actuated])
        self.upper = np.array([hi[idx[j]] for j in self.actuated])
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise InputError(f"{config.urdf}: every actuated joint needs finite limits")
        if not m.existFrame(config.palm_frame):
            raise InputError(f"{config.path}: field 'palm_frame': frame '{config.palm_frame}' is not in {config.urdf.name}")
        self.palm_id = m.getFrameId(config.palm_frame)
        # does any joint move the palm (a wrist)? Then its Jacobian enters the fingertips'
        self.palm_moves = m.frames[self.palm_id].parentJoint != 0
        self.finger_names = list(config.fingers)
        self.human_fingers = [config.fingers[f][1] for f in self.finger_names]
        self.tip_ids = []
        for f in self.finger_names:
            frame = config.fingers[f][0]
            if not m.existFrame(frame):
                raise InputError(f"{config.path}: fingers.{f}.tip_frame: frame '{frame}' is not in {config.urdf.name}")
            self.tip_ids.append(m.getFrameId(frame))
        # Per finger: the actuated joints that move its tip (its chain below the palm) and the chain's
        # first joint (the finger's base, where its length is measured from).
        palm_support = set(m.supports[m.frames[self.palm_id].parentJoint])
        self.finger_joints, self.finger_base_joint = [], []
        for tid in self.tip_ids:
            chain = [j for j in m.supports[m.frames[tid].parentJoint] if j not in palm_support and j != 0]
            cols = sorted({a for j in chain for a in np.nonzero(self.E[j - 1])[0]})
            self.finger_joints.append(np.array(cols, dtype=int))
            self.finger_base_joint.append(chain[0] if chain else 0)
        self.safe = self.clamp(0.5 * (self.lower + self.upper))
        for jn, v in config.safe_posture.items():
            if jn not in self.actuated:
                raise InputError(f"{config.path}: safe_posture.{jn}: no such actuated joint")
            self.safe[self.actuated.index(jn)] = float(v)
        self.safe = self.clamp(self.safe)

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def n(self) -> int:
        return len(self.actuated)

    def clamp(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def full(self, q: np.ndarray) -> np.ndarray:
        """All joints (mimic ones included) from the actuated ones."""
        return self.E @ q + self.c

    @property
    def kin(self):
        """The compiled kinematics (``retarget.kinematics.Kinematics``), built on first use."""
        k = self.__dict__.get("_kin")
        if k is None:
            from .kinematics import Kinematics

            k = self.__dict__["_kin"] = Kinematics.build(self)
        return k

    def fingertips(self, q: np.ndarray) -> np.ndarray:
        """(F, 3) fingertip positions in the palm frame, metres."""
        pin = self.pin
        pin.framesForwardKinematics(self.model, self.data, self.full(q))
        palm = self.data.oMf[self.palm_id]
        R, p = palm.rotation, palm.translation
        return np.array([R.T @ (self.data.oMf[i].translation - p) for i in self.tip_ids])

    def fingertips_and_bases(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F, 3) fingertips and (F, 3) the origins of each finger's first joint, in the palm frame."""
        tips = self.fingertips(q)  # runs the forward kinematics
        palm = self.data.oMf[self.palm_id]
        R, p = palm.rotation, palm.translation
        bases = np.array([R.T @ (self.data.oMi[j].translation - p) for j in self.finger_base_joint])
        return tips, bases

    def fingertip_jacobians(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fingertips (F, 3) in the palm frame and their Jacobians (F, 3, n_actuated)."""
        pin = self.pin
        qf = self.full(q)
        pin.computeJointJacobians(self.model, self.data, qf)
        pin.updateFramePlacements(self.model, self.data)
        palm = self.data.oMf[self.palm_id]
        R, p = palm.rotation, palm.translation
        Jp = pin.getFrameJacobian(self.model, self.data, self.palm_id, pin.LOCAL_WORLD_ALIGNED) \
            if self.palm_moves else None
        tips, Js = [], []
        for i in self.tip_ids:
            x = self.data.oMf[i].translation
            J = pin.getFrameJacobian(self.model, self.data, i, pin.LOCAL_WORLD_ALIGNED)[:3]
            d = x - p
            tips.append(R.T @ d)
            if Jp is None:
                Js.append(R.T @ J)
            else:
                # d/dq of Rᵀ(x - p), the palm moving too (a wrist in the chain): Rᵀ(J_x - J_p + [d]x ω_p)
                Js.append(R.T @ (J - Jp[:3] + _skew(d) @ Jp[3:]))
        Jt = np.array(Js) @ self.E  # chain rule through the mimic joints
        return np.array(tips), Jt


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
