"""``model_node``: the compositional NeRF autoencoder on the live camera streams.

Subscribes, for every camera of the calibration YAML, its ``image_topic`` (sensor_msgs/Image rgb8,
bgr8, rgba8 or bgra8) and its labels ``/<camera>/object_labels`` (mono8 from mask_node; parameter
``labels_topic``), both with sensor-data QoS, and pairs them by header stamp into one multi-view
observation (``nerfdyn_perception.observation_subscriber.ObservationSubscriber``, shared with
planner_node). The newest observation is encoded at most ``max_rate_hz`` times a second (older ones are
dropped, never queued) with ``WorldModel.encode_observation`` and published as:

``/nerfdyn/latents`` (std_msgs/Float32MultiArray, reliable, depth 10)
    The (m, k) latents, row-major. ``layout.dim[0]`` = (label ``'objects:<name_0>,...,<name_m-1>'``,
    size m, stride m * k), ``layout.dim[1]`` = (label ``'latent'``, size k, stride k), data_offset 0.
    The object names (object-table names; the pusher is the table entry with role ``pusher``) ride in the
    first dimension's label so that one message is self-contained; ``nerfdyn_common.latents`` defines the
    layout and reads it back. Float32MultiArray has no header: the matching stamp is that of the
    ``/nerfdyn/object_centers`` message published right before it.
``/nerfdyn/object_centers`` (geometry_msgs/PoseArray, reliable, depth 10)
    Frame = the calibration's ``frame_id`` ('world'), stamp = the observation's stamp; pose j = object j's
    center of mass x_com(z_j) (meters) with identity orientation, in the latents' order.
``/nerfdyn/render`` (sensor_msgs/Image rgb8, sensor-data QoS)
    The current latent state rendered from ``render_camera`` (every ``render_every``-th encoding, when
    ``render_enabled``); frame ``<camera>_optical_frame``, stamp = the observation's stamp.
``/diagnostics`` (diagnostic_msgs/DiagnosticArray, reliable)
    Every ``diagnostics_period`` s: status ``model_node`` with observations, encodings, dropped
    observations, renders, last/mean encode time (ms), the objects seen, and errors by reason.

Bad input — an image in another encoding or of another size than the calibration says, a truncated
message, a label image with values outside the object table or labels that cannot be objects (speckle;
``nerfdyn_perception.masks.label_problem``, checked on arrival: it never reaches the encoder), an
observation with no visible object, a state with NaN — is counted on /diagnostics and warned about (at
most once per ``warn_period`` s and reason), never a crash. A jump back in time (stamps
``time_jump_tolerance_s`` older than the newest seen, or /clock going back: a looped bag) restarts the
synchronizer with one warning, counted as ``time_jumps``. A bad parameter, checkpoint, object table or
calibration stops the node at start-up with a message and exit code 2. If the calibration file does not
exist yet (sim_node writes it at start-up), the node waits for it and then logs ``model_node ready: ...``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, Header

from nerfdyn_common import node_kit as kit
from nerfdyn_common.calibration import Calibration, PinholeCamera, default_calibration_path
from nerfdyn_common.latents import latents_message
from nerfdyn_common.node_kit import floats, ints
from nerfdyn_common.node_runner import StartupError, guarded_publisher, run_node
from nerfdyn_common.status import MODEL_STATUS, WARN
from nerfdyn_common.topics import CENTERS_TOPIC, LABELS_TOPIC, LATENTS_TOPIC, RELIABLE, RENDER_TOPIC, qos_profile
from nerfdyn_model.checkpoint import CheckpointError, default_checkpoint, load_checkpoint
from nerfdyn_model.model_io import (
    DEFAULT_EYE,
    DEFAULT_FOV_DEG,
    DEFAULT_RENDER_SIZE,
    DEFAULT_TARGET,
    ENCODE_FAILED,
    MAX_RENDER_SIDE,
    VIRTUAL,
    EncodedScene,
    EncodeError,
    LatestOnly,
    ModelStats,
    RenderCamera,
    RenderSpec,
    encode,
    render_camera,
    render_to_rgb8,
    should_render,
)
from nerfdyn_model.world_model import WorldModel, torch_device
from nerfdyn_perception.image_codec import ImageRejected, color_fields
from nerfdyn_perception.masks import ObjectTable, TableError, load_object_table
from nerfdyn_perception.observation import MultiViewObservation, ObservationSynchronizer
from nerfdyn_perception.observation_subscriber import ObservationSubscriber, SubscriberError

RELIABLE_QOS = qos_profile(RELIABLE)
POLL_S = 0.05           # how often a pending observation is checked against the rate limit

# name: (default, description, descriptor constraints); all read-only
PARAMETERS: dict[str, tuple] = {
    'checkpoint_path': ('', "autoencoder checkpoint.pt ('' = the one nerfdyn_model ships, models/default)", {}),
    'calibration_path': ('', 'calibration YAML (default $ROS_HOME/nerfdyn/calibration.yaml); cameras, image '
                             'topics and projections come from it', {}),
    'object_table_path': ('', "object table YAML, the one mask_node uses ('' = the packaged sim table)", {}),
    'labels_topic': (LABELS_TOPIC, 'label topic per camera (mask_node output); {camera} = '
                                                'calibration camera name', {}),
    'max_rate_hz': (2.0, 'at most this many encodings per second; older observations are dropped',
                    floats(0.01, 100.0)),
    'sync_slop_s': (0.01, 'largest stamp spread (s) of the images and labels paired into one observation',
                    floats(0.0, 1.0)),
    'min_pixels': (3, 'an object is encoded when it has at least this many label pixels in some view',
                   ints(1, 1_000_000)),
    'device': ('cpu', "torch device of the model: 'cpu', 'cuda' or 'cuda:N'", {}),
    'num_threads': (0, 'torch CPU threads (0 = torch default)', ints(0, 256)),
    'render_enabled': (True, 'publish /nerfdyn/render', {}),
    'render_every': (1, 'render every n-th encoding', ints(1, 1000)),
    'render_camera': (VIRTUAL, "'virtual' (render_eye, render_target, render_fov_deg) or a calibration camera "
                               'name (its K scaled to render_width x render_height)', {}),
    'render_eye': (list(DEFAULT_EYE), 'virtual camera position [x, y, z], meters, world frame', {}),
    'render_target': (list(DEFAULT_TARGET), 'point the virtual camera looks at [x, y, z], meters', {}),
    'render_fov_deg': (DEFAULT_FOV_DEG, 'virtual camera vertical field of view, degrees', floats(1.0, 170.0)),
    'render_width': (DEFAULT_RENDER_SIZE[0], 'render width, pixels', ints(1, MAX_RENDER_SIDE)),
    'render_height': (DEFAULT_RENDER_SIZE[1], 'render height, pixels', ints(1, MAX_RENDER_SIDE)),
    'time_jump_tolerance_s': (1.0, 'header stamps this much (s) older than the newest seen, or the clock going '
                                   'back by this much, are a jump back in time (a looped bag): the buffers start '
                                   'afresh, counted as time_jumps', floats(0.001, 3600.0)),
    'diagnostics_period': (1.0, 'seconds between /diagnostics reports', floats(0.05, 60.0)),
    'warn_period': (5.0, 'at most one warning per reason in this many seconds', floats(0.0, 3600.0)),
}


def _stamp(stamp_ns: int) -> Time:
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


class ModelNode(Node):
    """Thin adapter around ``WorldModel`` and ``model_io``; see the module docstring for topics."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__('model_node', **node_kwargs)
        p = kit.declare_parameters(self, PARAMETERS)
        kit.require_camera_placeholder('labels_topic', p['labels_topic'])   # checked again by ObservationSubscriber
        for name in ('render_eye', 'render_target'):
            if len(p[name]) != 3:
                raise StartupError(f'parameter {name}: expected [x, y, z], got {list(p[name])}')
        self.calibration_path = Path(p['calibration_path'] or default_calibration_path())
        self.labels_topic_format = p['labels_topic']
        self.min_pixels = p['min_pixels']
        self.slop_ns = round(p['sync_slop_s'] * 1e9)
        self.jump_tolerance_ns = round(p['time_jump_tolerance_s'] * 1e9)
        self.render_enabled, self.render_every = p['render_enabled'], p['render_every']
        self._warn = kit.Warnings(self, p['warn_period'])
        self.spec = RenderSpec(p['render_camera'], tuple(p['render_eye']), tuple(p['render_target']),
                               p['render_fov_deg'], p['render_width'], p['render_height'])
        self.render_cam: RenderCamera | None = None
        if self.render_enabled and self.spec.camera == VIRTUAL:
            try:
                self.render_cam = render_camera(self.spec)
            except ValueError as exc:
                raise StartupError(f'render parameters: {exc}') from exc
        with kit.startup_errors(ValueError, prefix='parameter device: '):
            device = torch_device(p['device'], p['num_threads'])
        with kit.startup_errors(TableError):
            self.table: ObjectTable = load_object_table(p['object_table_path'] or None)
        try:
            self.checkpoint_path = Path(p['checkpoint_path']) if p['checkpoint_path'] else default_checkpoint()
            autoencoder, _ = load_checkpoint(self.checkpoint_path, bf16=False)   # fp32 whatever it trained in
        except CheckpointError as exc:
            raise StartupError(f'checkpoint: {exc}') from exc
        self.model = WorldModel(autoencoder, device=device)

        self.gate = LatestOnly.for_rate(p['max_rate_hz'])
        self.stats = ModelStats()
        self.calibration: Calibration | None = None
        self.observations: ObservationSubscriber | None = None
        self.sync: ObservationSynchronizer | None = None
        # guarded: a callback still running while rclpy shuts down publishes nothing (and raises nothing)
        self._latents_pub = guarded_publisher(self, Float32MultiArray, LATENTS_TOPIC, RELIABLE_QOS)
        self._centers_pub = guarded_publisher(self, PoseArray, CENTERS_TOPIC, RELIABLE_QOS)
        self._render_pub = guarded_publisher(self, Image, RENDER_TOPIC, qos_profile_sensor_data) \
            if self.render_enabled else None
        self._diagnostics = kit.DiagnosticsPublisher(self)
        self.diagnostics_period = p['diagnostics_period']
        self._last_diag = time.monotonic()
        kit.steady_timer(self, self.diagnostics_period, self._publish_diagnostics)
        kit.steady_timer(self, min(POLL_S, self.gate.min_interval_s), self._encode_pending)
        kit.CalibrationWaiter(self, self.calibration_path, self._set_up, self._warn)

    # ------------------------------------------------------------------ set-up
    def _set_up(self, calibration: Calibration) -> None:
        if self.render_enabled and self.render_cam is None:
            try:
                self.render_cam = render_camera(self.spec, calibration)
            except ValueError as exc:
                raise StartupError(f'parameter render_camera: {exc}') from exc
        try:
            self.observations = ObservationSubscriber(self, calibration, self.table, self._add,
                                                      labels_topic=self.labels_topic_format, slop_ns=self.slop_ns,
                                                      on_reject=self._reject, jump_tolerance_ns=self.jump_tolerance_ns,
                                                      on_time_jump=self._on_time_jump)
        except SubscriberError as exc:
            raise StartupError(str(exc)) from exc
        self.calibration, self.sync = calibration, self.observations.sync
        c0 = calibration.cameras[0]
        render = f'{self.render_cam.describe()} every {self.render_every} encoding(s)' if self.render_cam else 'off'
        self.get_logger().info(
            f'model_node ready: checkpoint {self.checkpoint_path} (config {self.model.cfg.name}, '
            f'{self.model.cfg.image_size[0]}x{self.model.cfg.image_size[1]}, {self.model.device}); '
            f'{len(calibration.cameras)} cameras ({", ".join(calibration.names)}) {c0.width}x{c0.height}, labels on '
            f'{self.labels_topic_format}; at most {1.0 / self.gate.min_interval_s:.2f} Hz; render {render}; '
            f'calibration {self.calibration_path}')

    # ------------------------------------------------------------------ callbacks

    def _reject(self, cam: PinholeCamera, what: str, topic: str, exc: ImageRejected) -> None:
        self.stats.record_error(exc.reason)
        self._warn((cam.name, what, exc.reason), f'{cam.name}: dropped {what} from {topic}: {exc}; '
                                                 f'{self.stats.errors[exc.reason]} dropped for this reason so far')

    def _on_time_jump(self, what: str) -> None:
        self.gate.pending = None    # an observation from the old time line is not encoded after the jump
        self.get_logger().warn(f'{what}: a bag started over or a clock was reset; synchronizing afresh '
                               f'({self.sync.sync.stats.time_jumps} time jumps so far)')

    def _add(self, obs: MultiViewObservation | None) -> None:
        if obs is None:
            return
        self.stats.record_observation()
        self.gate.offer(obs)          # replaces (drops) an observation still waiting for the rate limit
        self._encode_pending()

    def _encode_pending(self) -> None:
        obs = self.gate.take(time.monotonic())
        if obs is None:
            return
        try:
            scene = encode(self.model, obs, self.min_pixels)
        except EncodeError as exc:
            self.stats.record_error(exc.reason)
            self._warn(('encode', exc.reason), f'observation at {obs.stamp_ns} ns not encoded: {exc}; '
                                               f'{self.stats.errors[exc.reason]} so far')
            return
        except Exception as exc:   # a model failure must not take the node down
            self.stats.record_error(ENCODE_FAILED)
            self._warn(('encode', ENCODE_FAILED), f'encoding the observation at {obs.stamp_ns} ns failed: '
                                                  f'{type(exc).__name__}: {exc}')
            return
        self._publish_scene(scene)
        self.stats.record_encoding(scene)
        if self.render_cam is not None and should_render(self.stats.encodings - 1, self.render_every):
            self._render(scene)

    # ------------------------------------------------------------------ publishing
    def _publish_scene(self, scene: EncodedScene) -> None:
        header = Header(stamp=_stamp(scene.stamp_ns), frame_id=self.calibration.frame_id)
        poses = []
        for x, y, z in scene.centers:
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = float(x), float(y), float(z)
            poses.append(pose)   # orientation: identity (Pose's default)
        self._centers_pub.publish(PoseArray(header=header, poses=poses))
        self._latents_pub.publish(latents_message(scene.latents, scene.names))

    def _render(self, scene: EncodedScene) -> None:
        cam = self.render_cam
        t0 = time.perf_counter()
        try:
            image = self.model.render(scene.state, torch.from_numpy(cam.projection).float(), cam.width, cam.height)
            rgb = render_to_rgb8(image)
        except Exception as exc:   # a model failure must not take the node down
            self.stats.record_error(ENCODE_FAILED)
            self._warn(('render', ENCODE_FAILED), f'rendering failed: {type(exc).__name__}: {exc}')
            return
        self.stats.record_render((time.perf_counter() - t0) * 1e3)
        header = Header(stamp=_stamp(scene.stamp_ns), frame_id=cam.frame_id)
        self._render_pub.publish(Image(header=header, **color_fields(rgb, 'rgb8')))

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        period = max(now - self._last_diag, 1e-6)
        self._last_diag = now
        if self.calibration is None:
            level, message, values = WARN, f'waiting for calibration {self.calibration_path}', {}
        else:
            s = self.sync.sync.stats
            extra = {'sync_matched': str(s.matched), 'sync_dropped': str(s.dropped), 'time_jumps': str(s.time_jumps),
                     'checkpoint': str(self.checkpoint_path), 'calibration': str(self.calibration_path),
                     'device': str(self.model.device),
                     'render_camera': self.render_cam.describe() if self.render_cam else 'off'}
            level, message, values = self.stats.report(period, self.gate.dropped, extra)
        self._diagnostics.publish(kit.diagnostic_status(MODEL_STATUS, level, message, values, str(self.model.device)))


def main(args: list[str] | None = None) -> int:
    """Entry point; ``args`` is a full argv (program name first), default ``sys.argv``."""
    return run_node(ModelNode, prog='model_node', parameters=PARAMETERS, argv=args,
                    description='Encode the synchronized camera images and object labels with the NeRF autoencoder: '
                                f'\n{LATENTS_TOPIC}, {CENTERS_TOPIC}, {RENDER_TOPIC}, status on /diagnostics.')


if __name__ == '__main__':
    sys.exit(main())
