"""The pybullet pushing cell: a table, box objects, a cylindrical pusher, optionally the Panda.

Pure module (no rclpy). ``sim_node`` and ``datagen`` both drive the cell through this API, so a
live simulation and a generated data set follow exactly the same physics and rendering.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pybullet as pb
import pybullet_data

from nerfdyn_common import cell
from nerfdyn_common.commands import CommandLimits, validate_command
from nerfdyn_sim.cameras import PinholeCamera, RigConfig, gl_view_from_camera, side_view_rig
from nerfdyn_sim.palette import MAX_OBJECTS, OBJECT_COLORS, PUSHER_COLOR

PANDA_EE_LINK = 11  # panda_grasptarget in pybullet_data's franka_panda/panda.urdf
PANDA_ARM_JOINTS = tuple(range(7))
PANDA_REST = (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.79)


@dataclass(frozen=True)
class CellConfig:
    """Geometry and physics of the cell (meters, seconds, kilograms).

    The workspace box X is 40 x 40 x 10 cm on the table top (paper). Boxes are sampled with five
    parameters each (length, width, x, y, yaw); their height is fixed.
    """

    workspace_min: tuple[float, float, float] = cell.WORKSPACE_MIN
    workspace_max: tuple[float, float, float] = cell.WORKSPACE_MAX
    box_half_extent_range: tuple[float, float] = (0.015, 0.04)
    box_height: float = 0.05
    box_mass: float = 0.3
    placement_margin: float = 0.03   # box footprint stays this far inside the workspace at reset
    placement_gap: float = 0.01      # minimum clearance between sampled objects
    pusher_radius: float = cell.PUSHER_RADIUS
    pusher_length: float = 0.08
    push_height: float = cell.PUSH_HEIGHT
    max_step: float = cell.MAX_STEP
    push_speed: float = 0.1          # m/s while executing a command
    lateral_friction: float = 0.5
    time_step: float = 1.0 / 240.0
    settle_speed: float = 2e-3       # m/s (and rad/s) under which objects count as settled
    max_settle_steps: int = 240
    show_panda: bool = False
    panda_base: tuple[float, float, float] = (-0.5, 0.0, 0.0)

    def limits(self) -> CommandLimits:
        return CommandLimits(
            workspace_min=self.workspace_min[:2],
            workspace_max=self.workspace_max[:2],
            push_height=self.push_height,
            max_step=self.max_step,
        )


@dataclass
class ObjectSpec:
    """One object of a scene. ``role`` is ``pusher`` or ``object``; poses are world-frame."""

    name: str
    role: str
    rgb: tuple[float, float, float]
    shape: str                         # 'box' or 'cylinder'
    size: tuple[float, float, float]   # box: full extents; cylinder: (2r, 2r, length)
    position: tuple[float, float, float]
    yaw: float = 0.0


@dataclass
class Scene:
    """A sampled scene: the objects (in label order) and the pusher."""

    seed: int
    objects: list[ObjectSpec]
    pusher: ObjectSpec
    config: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            'seed': self.seed,
            'objects': [asdict(o) for o in self.objects],
            'pusher': asdict(self.pusher),
            'config': self.config,
        }

    @staticmethod
    def from_dict(d: dict) -> Scene:
        def obj(o: dict) -> ObjectSpec:
            return ObjectSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in o.items()})

        return Scene(int(d['seed']), [obj(o) for o in d['objects']], obj(d['pusher']), d.get('config', {}))


@dataclass
class StepResult:
    """Outcome of one pusher command."""

    accepted: bool
    reason: str | None
    physics_steps: int = 0


def sample_scene(rng: np.random.Generator, num_objects: int, cfg: CellConfig, seed: int = -1) -> Scene:
    """Sample ``num_objects`` non-overlapping boxes and a free pusher position.

    Colors are drawn without replacement from the whole palette.
    """
    if not 0 <= num_objects <= MAX_OBJECTS:
        raise ValueError(f'num_objects must be in 0..{MAX_OBJECTS} (palette size), got {num_objects}')
    lo = np.array(cfg.workspace_min[:2])
    hi = np.array(cfg.workspace_max[:2])
    color_idx = sorted(rng.choice(len(OBJECT_COLORS), size=num_objects, replace=False).tolist())
    placed: list[tuple[np.ndarray, float]] = []  # (center, bounding radius)
    objects = []
    for ci in color_idx:
        for _ in range(1000):
            half = rng.uniform(*cfg.box_half_extent_range, size=2)
            radius = float(np.hypot(*half))
            xy = rng.uniform(lo + cfg.placement_margin + radius, hi - cfg.placement_margin - radius)
            yaw = float(rng.uniform(-math.pi, math.pi))
            if all(np.linalg.norm(xy - c) > radius + r + cfg.placement_gap for c, r in placed):
                break
        else:
            raise RuntimeError(f'could not place {num_objects} objects without overlap')
        placed.append((xy, radius))
        color = OBJECT_COLORS[ci]
        objects.append(ObjectSpec(
            name=color.name, role='object', rgb=color.rgb, shape='box',
            size=(float(2 * half[0]), float(2 * half[1]), float(cfg.box_height)),
            position=(float(xy[0]), float(xy[1]), float(cfg.box_height / 2)), yaw=yaw,
        ))
    r = cfg.pusher_radius
    for _ in range(1000):
        xy = rng.uniform(lo + r, hi - r)
        if all(np.linalg.norm(xy - c) > rad + r + cfg.placement_gap for c, rad in placed):
            break
    else:
        raise RuntimeError('could not place the pusher')
    pusher = ObjectSpec(
        name=PUSHER_COLOR.name, role='pusher', rgb=PUSHER_COLOR.rgb, shape='cylinder',
        size=(float(2 * r), float(2 * r), float(cfg.pusher_length)),
        position=(float(xy[0]), float(xy[1]), float(cfg.push_height)),
    )
    return Scene(seed=seed, objects=objects, pusher=pusher)


def scene_from_layout(layout: dict, cfg: CellConfig | None = None, seed: int = -1) -> Scene:
    """A Scene from a plain layout — the ``initial`` section of a planner task file::

        objects: [{name: blue, size: [0.06, 0.04], xy: [0.06, -0.06], yaw: 0.3}, ...]   # m, rad
        pusher: {xy: [0.0, -0.16]}

    Box heights, the pusher's size and the push height come from ``cfg``; colors from the palette, so
    object names must be palette colors. Raises ValueError naming the bad entry.
    """
    from nerfdyn_sim.palette import object_color

    cfg = cfg or CellConfig()
    if not isinstance(layout, dict) or not isinstance(layout.get('objects'), list) or 'pusher' not in layout:
        raise ValueError("a layout needs 'objects' (a list) and 'pusher'")
    objects = []
    for i, o in enumerate(layout['objects']):
        try:
            rgb = object_color(o['name']).rgb
            (length, width), (x, y), yaw = o['size'], o['xy'], float(o.get('yaw', 0.0))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f'layout object {i}: {exc}') from None
        values = np.array([length, width, x, y, yaw], dtype=np.float64)
        if not np.all(np.isfinite(values)) or min(length, width) <= 0:
            raise ValueError(f'layout object {i} ({o["name"]}): sizes must be positive and numbers finite')
        objects.append(ObjectSpec(name=o['name'], role='object', rgb=rgb, shape='box',
                                  size=(float(length), float(width), float(cfg.box_height)),
                                  position=(float(x), float(y), float(cfg.box_height / 2)), yaw=yaw))
    try:
        px, py = (float(v) for v in layout['pusher']['xy'])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f'layout pusher: {exc}') from None
    r = float(cfg.pusher_radius)
    pusher = ObjectSpec(name=PUSHER_COLOR.name, role='pusher', rgb=PUSHER_COLOR.rgb, shape='cylinder',
                        size=(2 * r, 2 * r, float(cfg.pusher_length)), position=(px, py, float(cfg.push_height)))
    return Scene(seed=seed, objects=objects, pusher=pusher)


class PushingCell:
    """A pybullet DIRECT-mode pushing cell with a rig of cameras.

    Usage::

        cell = PushingCell(CellConfig(), RigConfig(width=64, height=64))
        cell.reset(seed=3, num_objects=4)
        cell.command_pusher((0.05, 0.0, cell.config.push_height))
        images = cell.render()            # (V, H, W, 3) uint8
    """

    def __init__(self, config: CellConfig | None = None, rig: RigConfig | None = None):
        self.config = config or CellConfig()
        self.rig = rig or RigConfig()
        self.cameras: list[PinholeCamera] = side_view_rig(self.rig)
        self._client = pb.connect(pb.DIRECT)
        self._views = [gl_view_from_camera(c) for c in self.cameras]
        aspect = self.rig.width / self.rig.height
        self._proj = pb.computeProjectionMatrixFOV(
            self.rig.vertical_fov_deg, aspect, self.rig.near, self.rig.far)
        self.scene: Scene | None = None
        self._object_ids: list[int] = []
        self._pusher_id = -1
        self._pusher_constraint = -1
        self._panda_id = -1
        self._pusher_target = np.zeros(3)

    # ------------------------------------------------------------------ scene
    def reset(self, seed: int, num_objects: int) -> Scene:
        """Sample and build a new scene from ``seed`` (same seed, same scene)."""
        scene = sample_scene(np.random.default_rng(seed), num_objects, self.config, seed=seed)
        self.build(scene)
        return scene

    def build(self, scene: Scene) -> None:
        """Build ``scene`` in a fresh physics world."""
        c, cid = self.config, self._client
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(c.time_step, physicsClientId=cid)
        pb.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=cid)
        table_col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[1.0, 1.0, 0.01], physicsClientId=cid)
        table_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[1.0, 1.0, 0.01],
                                         rgbaColor=[0.6, 0.6, 0.6, 1.0], specularColor=[0, 0, 0],
                                         physicsClientId=cid)
        table = pb.createMultiBody(0, table_col, table_vis, basePosition=[0, 0, -0.01], physicsClientId=cid)
        pb.changeDynamics(table, -1, lateralFriction=c.lateral_friction, physicsClientId=cid)
        self._object_ids = [self._create_body(o, c.box_mass) for o in scene.objects]
        self._pusher_id = self._create_body(scene.pusher, 1.0)
        pb.changeDynamics(self._pusher_id, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        self._pusher_target = np.array(scene.pusher.position, dtype=np.float64)
        self._pusher_constraint = pb.createConstraint(
            self._pusher_id, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0],
            self._pusher_target.tolist(), physicsClientId=cid)
        pb.changeConstraint(self._pusher_constraint, maxForce=500.0, physicsClientId=cid)
        self._panda_id = -1
        if c.show_panda:
            self._load_panda()
        scene.config = {'cell': asdict(c), 'rig': asdict(self.rig)}
        self.scene = scene
        self._settle()

    def _create_body(self, o: ObjectSpec, mass: float) -> int:
        cid = self._client
        if o.shape == 'box':
            half = [s / 2 for s in o.size]
            col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[*o.rgb, 1.0],
                                       specularColor=[0, 0, 0], physicsClientId=cid)
        elif o.shape == 'cylinder':
            r, length = o.size[0] / 2, o.size[2]
            col = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=r, height=length, physicsClientId=cid)
            vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=r, length=length, rgbaColor=[*o.rgb, 1.0],
                                       specularColor=[0, 0, 0], physicsClientId=cid)
        else:
            raise ValueError(f'unknown shape {o.shape!r}')
        orn = pb.getQuaternionFromEuler([0, 0, o.yaw])
        body = pb.createMultiBody(mass, col, vis, basePosition=list(o.position), baseOrientation=orn,
                                  physicsClientId=cid)
        pb.changeDynamics(body, -1, lateralFriction=self.config.lateral_friction, physicsClientId=cid)
        return body

    def _load_panda(self) -> None:
        cid = self._client
        pb.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        self._panda_id = pb.loadURDF('franka_panda/panda.urdf', basePosition=list(self.config.panda_base),
                                     useFixedBase=True, physicsClientId=cid)
        # The arm only shows where the pusher is held: it never collides with the scene.
        for link in range(-1, pb.getNumJoints(self._panda_id, physicsClientId=cid)):
            pb.setCollisionFilterGroupMask(self._panda_id, link, 0, 0, physicsClientId=cid)
        for j, q in zip(PANDA_ARM_JOINTS, PANDA_REST, strict=True):
            pb.resetJointState(self._panda_id, j, q, physicsClientId=cid)
        self._follow_with_panda()

    def _follow_with_panda(self) -> None:
        if self._panda_id < 0:
            return
        cid = self._client
        pos, _ = pb.getBasePositionAndOrientation(self._pusher_id, physicsClientId=cid)
        grasp = [pos[0], pos[1], pos[2] + self.config.pusher_length / 2 + 0.01]
        down = pb.getQuaternionFromEuler([math.pi, 0.0, 0.0])
        q = pb.calculateInverseKinematics(self._panda_id, PANDA_EE_LINK, grasp, down,
                                          restPoses=list(PANDA_REST) + [0.0] * 5,
                                          maxNumIterations=50, physicsClientId=cid)
        for j in PANDA_ARM_JOINTS:
            pb.resetJointState(self._panda_id, j, q[j], physicsClientId=cid)

    # ------------------------------------------------------------------ motion
    def command_pusher(self, position, last_commanded=None) -> StepResult:
        """Move the pusher to ``position`` (x, y, z) in a straight line, then let objects settle.

        The command is validated first (finite, inside the workspace, at the push height, at most
        ``max_step`` from the current target); a rejected command moves nothing.
        """
        reference = self._pusher_target if last_commanded is None else np.asarray(last_commanded)
        reason = validate_command(position, reference, self.config.limits())
        if reason is not None:
            return StepResult(False, reason)
        target = np.array([position[0], position[1], self.config.push_height], dtype=np.float64)
        start = self._pusher_target.copy()
        dist = float(np.linalg.norm(target[:2] - start[:2]))
        n = max(1, math.ceil(dist / (self.config.push_speed * self.config.time_step)))
        cid = self._client
        for k in range(1, n + 1):
            pivot = start + (target - start) * (k / n)
            pb.changeConstraint(self._pusher_constraint, jointChildPivot=pivot.tolist(), maxForce=500.0,
                                physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
        self._pusher_target = target
        steps = n + self._settle()
        self._follow_with_panda()
        return StepResult(True, None, steps)

    def _settle(self) -> int:
        cid = self._client
        for k in range(1, self.config.max_settle_steps + 1):
            pb.stepSimulation(physicsClientId=cid)
            if k % 4:
                continue
            moving = False
            for body in (*self._object_ids, self._pusher_id):
                lin, ang = pb.getBaseVelocity(body, physicsClientId=cid)
                if max(map(abs, lin)) > self.config.settle_speed or max(map(abs, ang)) > self.config.settle_speed:
                    moving = True
                    break
            if not moving:
                return k
        return self.config.max_settle_steps

    # ------------------------------------------------------------------ state
    @property
    def pusher_target(self) -> np.ndarray:
        """(3,) the last accepted pusher command (the reference for the next step)."""
        return self._pusher_target.copy()

    def object_poses(self) -> np.ndarray:
        """(N, 7) object poses [x, y, z, qx, qy, qz, qw] in label order."""
        return np.array([self._pose(b) for b in self._object_ids]).reshape(-1, 7)

    def pusher_pose(self) -> np.ndarray:
        """(7,) pusher pose [x, y, z, qx, qy, qz, qw]."""
        return self._pose(self._pusher_id)

    def _pose(self, body: int) -> np.ndarray:
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self._client)
        return np.array([*pos, *orn])

    def objects_outside_workspace(self) -> list[str]:
        """Names of objects whose center has left the workspace footprint (or fallen off)."""
        lo, hi = self.config.workspace_min, self.config.workspace_max
        out = []
        for spec, pose in zip(self.scene.objects, self.object_poses(), strict=True):
            x, y, z = pose[:3]
            if not (lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]) or z < -0.05:
                out.append(spec.name)
        return out

    # ------------------------------------------------------------------ cameras
    def render(self, segmentation: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Render all cameras.

        Returns:
            images: (V, H, W, 3) uint8 RGB; with ``segmentation=True`` also (V, H, W) int32 labels
            (0 background/table, k = k-th object of the scene, N + 1 the pusher, -1 the Panda).
        """
        W, H = self.rig.width, self.rig.height
        flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
        images = np.empty((len(self.cameras), H, W, 3), dtype=np.uint8)
        segs = np.zeros((len(self.cameras), H, W), dtype=np.int32) if segmentation else None
        for i, view in enumerate(self._views):
            _, _, rgba, _, seg = pb.getCameraImage(
                W, H, view, self._proj, renderer=pb.ER_TINY_RENDERER, shadow=0, flags=flags,
                lightDirection=[0.3, 0.2, 1.0], physicsClientId=self._client)
            images[i] = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[..., :3]
            if segmentation:
                segs[i] = self._labels_from_body_ids(np.asarray(seg, dtype=np.int32).reshape(H, W))
        return (images, segs) if segmentation else images

    def _labels_from_body_ids(self, seg: np.ndarray) -> np.ndarray:
        body = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        labels = np.zeros_like(body)
        for k, b in enumerate(self._object_ids, start=1):
            labels[body == b] = k
        labels[body == self._pusher_id] = len(self._object_ids) + 1
        if self._panda_id >= 0:
            labels[body == self._panda_id] = -1
        return labels

    def close(self) -> None:
        if self._client >= 0:
            pb.disconnect(physicsClientId=self._client)
            self._client = -1

    def __enter__(self) -> PushingCell:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
