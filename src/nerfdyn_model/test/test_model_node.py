"""model_node's pure logic (``nerfdyn_model.model_io``): render cameras, the latents layout, rate limiting,
stats, and one encoding of a rendered sim observation with the shipped autoencoder. No ROS graph here
(the real-process test is tests/test_model_graph.py)."""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from nerfdyn_common.latents import latents_layout, parse_latents
from nerfdyn_common.status import ERROR, OK, WARN
from nerfdyn_model.geometry import project
from nerfdyn_model.model_io import (
    DEFAULT_RENDER_SIZE,
    ENCODE_FAILED,
    NO_OBJECTS,
    NON_FINITE,
    VIRTUAL,
    EncodedScene,
    EncodeError,
    LatestOnly,
    ModelStats,
    RenderSpec,
    encode,
    look_at_camera_from_world,
    look_at_projection,
    render_camera,
    render_to_rgb8,
    should_render,
    state_problem,
    virtual_intrinsics,
)


def _pixels(P: np.ndarray, points) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    uvw = pts @ P[:, :3].T + P[:, 3]
    return uvw[:, :2] / uvw[:, 2:3], uvw[:, 2]


# ---------------------------------------------------------------------- cameras
def test_look_at_matches_the_sim_rigs_opencv_convention():
    from nerfdyn_sim.cameras import camera_from_gl_view, look_at_view_matrix

    for eye, target in [((0.39, 0.39, 0.38), (0.0, 0.0, 0.02)), ((-0.2, 0.5, 0.3), (0.05, -0.02, 0.0))]:
        ours = look_at_camera_from_world(eye, target)
        sim = camera_from_gl_view(look_at_view_matrix(np.array(eye), np.array(target)))
        np.testing.assert_allclose(ours, sim, atol=1e-12)


def test_virtual_camera_centers_the_target_and_spans_the_field_of_view():
    W, H, fov = 96, 80, 50.0
    eye, target = np.array([0.1, -0.4, 0.5]), np.array([0.0, 0.02, 0.03])
    P = look_at_projection(eye, target, fov, W, H)
    uv, depth = _pixels(P, target)
    np.testing.assert_allclose(uv[0], [(W - 1) / 2, (H - 1) / 2], atol=1e-9)
    assert depth[0] == pytest.approx(np.linalg.norm(target - eye))
    # a point fov/2 above the optical axis lands on the top edge of the image (v = -0.5, pixel-center convention)
    T = look_at_camera_from_world(eye, target)
    up_cam = np.array([0.0, -math.tan(math.radians(fov / 2)), 1.0])
    top = T[:3, :3].T @ (up_cam - T[:3, 3])
    np.testing.assert_allclose(_pixels(P, top)[0][0], [(W - 1) / 2, -0.5], atol=1e-9)
    # world up is image up: a point above the target has a smaller row
    assert _pixels(P, target + [0, 0, 0.05])[0][0, 1] < (H - 1) / 2
    # the model's own projection helper agrees
    uv_t, _ = project(torch.from_numpy(target[None]), torch.from_numpy(P)[None])
    np.testing.assert_allclose(uv_t[0, 0].numpy(), uv[0], atol=1e-9)


def test_default_virtual_camera_sees_the_whole_workspace():
    cam = render_camera(RenderSpec())
    assert (cam.name, cam.width, cam.height, cam.frame_id) == (VIRTUAL, *DEFAULT_RENDER_SIZE, 'virtual_optical_frame')
    corners = list(itertools.product([-0.2, 0.2], [-0.2, 0.2], [0.0, 0.1]))
    uv, depth = _pixels(cam.projection, corners)
    assert np.all(depth > 0)
    assert np.all(uv >= 2) and np.all(uv[:, 0] <= cam.width - 3) and np.all(uv[:, 1] <= cam.height - 3), uv
    # top-down-ish: the camera is at least 45 degrees above the table
    C = -np.linalg.inv(cam.projection[:, :3]) @ cam.projection[:, 3]
    assert math.degrees(math.atan2(C[2], math.hypot(C[0], C[1]))) > 45


def test_a_camera_straight_above_the_table_is_well_defined():
    P = look_at_projection((0.0, 0.0, 0.8), (0.0, 0.0, 0.0), 45.0, 64, 64)
    assert np.all(np.isfinite(P))
    uv, _ = _pixels(P, [[0, 0, 0], [0, 0.1, 0], [0.1, 0, 0]])
    np.testing.assert_allclose(uv[0], [31.5, 31.5])
    assert uv[1, 1] < uv[0, 1]      # world +y points up in the image
    assert uv[2, 0] > uv[0, 0]      # world +x points right


@pytest.mark.parametrize('kwargs,text', [
    (dict(eye=(0.1, 0.2, 0.3), target=(0.1, 0.2, 0.3)), 'coincide'),
    (dict(eye=(0.1, 0.2)), 'expected 3 finite numbers'),
    (dict(target=(0.0, float('nan'), 0.0)), 'expected 3 finite numbers'),
    (dict(fov_deg=0.0), 'field of view'),
    (dict(fov_deg=180.0), 'field of view'),
    (dict(width=0), 'render width'),
    (dict(height=5000), 'render height'),
])
def test_bad_virtual_camera_values_raise_a_clear_error(kwargs, text):
    with pytest.raises(ValueError, match=text):
        render_camera(RenderSpec(**kwargs))


def test_render_camera_can_be_a_calibrated_camera_scaled_to_the_render_size(tmp_path):
    from nerfdyn_common.calibration import load_calibration, write_calibration
    from nerfdyn_sim.cameras import RigConfig, side_view_rig

    calibration = load_calibration(write_calibration(tmp_path / 'calib.yaml', side_view_rig(RigConfig())))
    cam = render_camera(RenderSpec('cam1', width=128, height=96), calibration)
    assert (cam.name, cam.width, cam.height, cam.frame_id) == ('cam1', 128, 96, 'cam1_optical_frame')
    np.testing.assert_allclose(cam.projection, calibration.camera('cam1').scaled(128, 96).projection)
    # the world origin lands at the same relative image position as in the 64 x 64 camera
    uv64, _ = _pixels(calibration.camera('cam1').projection, [0, 0, 0.02])
    uv, _ = _pixels(cam.projection, [0, 0, 0.02])
    np.testing.assert_allclose((uv[0] + 0.5) / [128, 96], (uv64[0] + 0.5) / 64, atol=1e-9)
    with pytest.raises(ValueError, match=r"'cam9' is neither 'virtual' nor a camera of .*cam0, cam1, cam2, cam3"):
        render_camera(RenderSpec('cam9'), calibration)
    with pytest.raises(ValueError, match='needs the calibration'):
        render_camera(RenderSpec('cam1'))


def test_virtual_intrinsics():
    K = virtual_intrinsics(128, 64, 90.0)
    np.testing.assert_allclose(K, [[32.0, 0, 63.5], [0, 32.0, 31.5], [0, 0, 1]])


# ---------------------------------------------------------------------- messages
def test_latents_layout_is_row_major_and_carries_the_names():
    z = np.arange(15, dtype=np.float32).reshape(3, 5)
    layout = latents_layout(z, ('red', 'orange', 'cyan'))
    assert layout.dims == (('objects:red,orange,cyan', 3, 15), ('latent', 5, 5)) and layout.data_offset == 0
    assert layout.data.dtype == np.float32 and layout.data.tolist() == list(range(15))
    names, back = parse_latents(layout.dims, layout.data.tolist())
    assert names == ('red', 'orange', 'cyan')
    np.testing.assert_array_equal(back, z)
    # a single object, and an offset
    names, back = parse_latents((('objects:red', 1, 2), ('latent', 2, 2)), [9.0, 1.0, 2.0], data_offset=1)
    assert names == ('red',) and back.tolist() == [[1.0, 2.0]]


@pytest.mark.parametrize('call,text', [
    (lambda: latents_layout(np.zeros((2, 4)), ('red',)), 'expected'),
    (lambda: latents_layout(np.zeros((1, 4)), ('a,b',)), 'free of'),
    (lambda: parse_latents((('things:red', 1, 2), ('latent', 2, 2)), [0, 0]), 'dimension labels'),
    (lambda: parse_latents((('objects:red,blue', 1, 2), ('latent', 2, 2)), [0, 0]), '2 object names for 1'),
    (lambda: parse_latents((('objects:red', 1, 2), ('latent', 2, 2)), [0]), '1 numbers'),
    (lambda: parse_latents((('objects:red', 1, 2),), [0]), 'expected 2 dimensions'),
])
def test_bad_latent_layouts_raise(call, text):
    with pytest.raises(ValueError, match=text):
        call()


def test_render_to_rgb8_clips_and_removes_nan():
    img = torch.tensor([[[0.0, 0.5, 1.0], [float('nan'), -1.0, 2.0]]])
    out = render_to_rgb8(img)
    assert out.dtype == np.uint8 and out.shape == (1, 2, 3) and out.flags.c_contiguous
    assert out.tolist() == [[[0, 128, 255], [0, 0, 255]]]
    with pytest.raises(ValueError, match=r'\(H, W, 3\)'):
        render_to_rgb8(np.zeros((4, 4)))


def test_state_problem():
    assert state_problem(np.zeros((2, 8)), np.zeros((2, 3))) is None
    z = np.zeros((3, 8))
    z[1, 2] = np.nan
    assert 'latents' in state_problem(z, np.zeros((3, 3))) and '[1]' in state_problem(z, np.zeros((3, 3)))
    c = np.zeros((3, 3))
    c[2] = np.inf
    assert 'centers' in state_problem(np.zeros((3, 8)), c)
    assert 'do not form' in state_problem(np.zeros((3, 8)), np.zeros((2, 3)))


# ---------------------------------------------------------------------- rate limiting
def test_latest_only_hands_out_the_newest_item_at_the_rate_and_drops_the_rest():
    gate = LatestOnly.for_rate(2.0)
    assert gate.min_interval_s == 0.5
    assert gate.take(0.0) is None                 # nothing offered
    gate.offer('a')
    assert gate.take(0.0) == 'a'                  # the first one goes at once
    gate.offer('b')
    gate.offer('c')                               # 'b' is dropped, not queued
    assert gate.take(0.2) is None and gate.due_in(0.2) == pytest.approx(0.3)
    assert gate.take(0.5) == 'c' and gate.take(0.6) is None
    gate.offer('d')
    assert gate.take(2.0) == 'd'                  # long after: at once
    assert (gate.offered, gate.taken, gate.dropped) == (4, 3, 1)
    for bad in (0.0, -1.0, float('inf')):
        with pytest.raises(ValueError, match='max_rate_hz'):
            LatestOnly.for_rate(bad)


def test_should_render_every_nth_encoding():
    assert [should_render(i, 1) for i in range(3)] == [True] * 3
    assert [should_render(i, 3) for i in range(7)] == [True, False, False, True, False, False, True]
    with pytest.raises(ValueError):
        should_render(0, 0)


# ---------------------------------------------------------------------- diagnostics
def _scene(names=('red', 'orange'), ms=120.0) -> EncodedScene:
    return EncodedScene(5, names, np.zeros((len(names), 4), np.float32), np.zeros((len(names), 3)), 0, ms, None)


def test_model_stats_report():
    st = ModelStats()
    level, message, values = st.report(1.0)
    assert level == WARN and message == 'no observations yet' and values['encodings'] == '0'
    st.record_observation()
    st.record_encoding(_scene(ms=100.0))
    st.record_encoding(_scene(ms=200.0))
    st.record_render(300.0)
    level, message, values = st.report(2.0, dropped=3, extra={'device': 'cpu'})
    assert level == OK and '1.0 Hz' in message and '150 ms' in message and '2 objects' in message
    assert values['encodings'] == '2' and values['dropped_observations'] == '3' and values['renders'] == '1'
    assert values['last_encode_ms'] == '200.0' and values['mean_encode_ms'] == '150.0'
    assert values['objects_seen'] == '2' and values['objects'] == 'red,orange' and values['device'] == 'cpu'
    assert values['errors'] == '0' and values['last_stamp_ns'] == '5'
    level, message, _ = st.report(1.0)           # the window was reset
    assert level == WARN and 'no encoding for 1.0 s' in message
    st.record_error('encoding')
    st.record_error(NO_OBJECTS)
    level, message, values = st.report(1.0)
    assert level == WARN and '2 inputs' in message
    assert values['errors'] == '2' and values['errors_encoding'] == '1' and values[f'errors_{NO_OBJECTS}'] == '1'
    st.record_error(NON_FINITE)
    level, _, values = st.report(1.0)
    assert level == ERROR and values['errors'] == '3' and values[f'errors_{ENCODE_FAILED}'] == '0'


# ---------------------------------------------------------------------- encoding
@pytest.fixture(scope='module')
def sim_observation():
    """A 64 x 64 four-view observation of a 4-box sim scene (seed 3) with color-threshold labels, and the
    ground-truth centers by object name."""
    from nerfdyn_perception.masks import Masker, load_object_table
    from nerfdyn_perception.observation import MultiViewObservation
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import PushingCell

    with PushingCell(rig=RigConfig(width=64, height=64)) as cell:
        scene = cell.reset(3, 4)
        images = cell.render()
        gt = {o.name: p[:3] for o, p in zip(scene.objects, cell.object_poses(), strict=True)}
        gt[scene.pusher.name] = cell.pusher_pose()[:3]
        projections = np.stack([c.projection for c in cell.cameras])
        names = tuple(c.name for c in cell.cameras)
    table = load_object_table()
    labels = np.stack([Masker(table).labels(im) for im in images])
    obs = MultiViewObservation(123, images, labels, projections, names, table.names, table.roles)
    return obs, gt


@pytest.fixture(scope='module')
def world_model():
    from nerfdyn_model.checkpoint import CheckpointError, default_checkpoint, load_checkpoint
    from nerfdyn_model.world_model import WorldModel

    try:
        ae, _ = load_checkpoint(default_checkpoint())
    except CheckpointError as exc:
        pytest.skip(f'no shipped autoencoder: {exc}')
    return WorldModel(ae)


def test_encode_a_sim_observation_with_the_shipped_model(sim_observation, world_model):
    obs, gt = sim_observation
    scene = encode(world_model, obs)
    assert scene.stamp_ns == 123 and set(scene.names) == set(gt) and scene.names[scene.pusher] == 'red'
    assert scene.latents.shape == (len(gt), world_model.cfg.latent_dim) and scene.latents.dtype == np.float32
    errors = {n: float(np.linalg.norm(c - gt[n])) for n, c in zip(scene.names, scene.centers, strict=True)}
    assert max(errors.values()) < 0.03, errors      # the shipped model: ~1 cm
    names, z = parse_latents(latents_layout(scene.latents, scene.names).dims, scene.latents.reshape(-1))
    assert names == scene.names and np.array_equal(z, scene.latents)
    # the rendering from the default virtual camera shows the objects
    cam = render_camera(RenderSpec(width=48, height=40))
    rgb = render_to_rgb8(world_model.render(scene.state, torch.from_numpy(cam.projection).float(), 48, 40))
    assert rgb.shape == (40, 48, 3) and (rgb.max(-1) > 40).mean() > 0.02


def test_encode_reports_no_objects_and_non_finite_states(sim_observation, world_model):
    from dataclasses import replace

    obs, _ = sim_observation
    with pytest.raises(EncodeError) as info:
        encode(world_model, replace(obs, labels=np.zeros_like(obs.labels)))
    assert info.value.reason == NO_OBJECTS

    class NanModel:
        def encode_observation(self, obs, min_pixels=3):
            return SimpleNamespace(latents=torch.full((2, 4), float('nan')), com=torch.zeros(2, 3),
                                   labels=torch.tensor([1, 2]), pusher=0)

    with pytest.raises(EncodeError) as info:
        encode(NanModel(), obs)
    assert info.value.reason == NON_FINITE and 'latents' in str(info.value)
