"""Calibration loading and validation, camera matrices, and the camera_info check."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

from nerfdyn_common.calibration import (
    CalibrationError,
    CameraInfoMismatch,
    calibration_dict,
    camera_info_problems,
    check_camera_info,
    load_calibration,
    parse_calibration,
    write_calibration,
)
from nerfdyn_sim.cameras import RigConfig, side_view_rig


@pytest.fixture(scope='module')
def rig():
    return side_view_rig(RigConfig(width=64, height=48))


@pytest.fixture
def calib_doc(rig):
    return calibration_dict(rig)


def test_loads_what_the_sim_writes(tmp_path, rig):
    path = write_calibration(tmp_path / 'calibration.yaml', rig)
    calib = load_calibration(path)
    assert calib.frame_id == 'world'
    assert calib.names == ('cam0', 'cam1', 'cam2', 'cam3')
    P = calib.projections()
    assert P.shape == (4, 3, 4)
    for cam, sim_cam, p in zip(calib.cameras, rig, P, strict=True):
        assert (cam.width, cam.height) == (64, 48)
        assert cam.image_topic == f'/{cam.name}/image_raw' and cam.camera_info_topic == f'/{cam.name}/camera_info'
        np.testing.assert_allclose(cam.K, sim_cam.K)
        np.testing.assert_allclose(cam.world_from_camera, sim_cam.world_from_camera, atol=1e-9)
        # P = K [R | t] with (R, t) = camera_from_world: the camera center maps to 0, and the sim agrees.
        np.testing.assert_allclose(p, sim_cam.projection, atol=1e-9)
        center = cam.world_from_camera[:3, 3]
        np.testing.assert_allclose(p @ np.append(center, 1.0), 0.0, atol=1e-9)
        np.testing.assert_allclose(p[:, :3], cam.K @ cam.camera_from_world[:3, :3])


def test_projection_puts_the_table_center_near_the_image_center(calib_doc):
    calib = parse_calibration(calib_doc)
    for cam in calib.cameras:
        uv, depth = cam.project(np.array([[0.0, 0.0, 0.02]]))   # the rig's look-at target
        assert depth[0] > 0
        np.testing.assert_allclose(uv[0], cam.K[:2, 2], atol=1e-6)


def test_scaled_matches_the_sim_camera(calib_doc, rig):
    cam = parse_calibration(calib_doc).cameras[1]
    scaled = cam.scaled(640, 480)
    np.testing.assert_allclose(scaled.K, rig[1].scaled(640, 480).K)
    assert (scaled.width, scaled.height) == (640, 480)


def _mutate(doc, path, value):
    doc = copy.deepcopy(doc)
    target = doc
    for key in path[:-1]:
        target = target[key]
    if value is _DELETE:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return doc


_DELETE = object()


@pytest.mark.parametrize(('path', 'value', 'expected'), [
    (('frame_id',), _DELETE, 'frame_id: expected a non-empty string'),
    (('cameras',), [], 'cameras: expected a non-empty list'),
    (('cameras', 2, 'K'), [1.0] * 8, r"cameras\[2\] \('cam2'\): K: expected 9 numbers, got 8"),
    (('cameras', 1, 'K'), _DELETE, r"cameras\[1\] \('cam1'\): missing field\(s\) \['K'\]"),
    (('cameras', 0, 'K', 0), 'fx', r"cameras\[0\] \('cam0'\): K\[0\]: expected a number"),
    (('cameras', 0, 'K', 0), -50.0, r"\('cam0'\): K: focal lengths must be positive"),
    (('cameras', 0, 'K', 8), 2.0, r"\('cam0'\): K: expected row-major"),
    (('cameras', 3, 'K', 2), 500.0, r"\('cam3'\): K: principal point \(500.0, .*\) outside the 64x48 image"),
    (('cameras', 1, 'width'), 0, r"\('cam1'\): width: expected an integer"),
    (('cameras', 1, 'height'), 48.5, r"\('cam1'\): height: expected an integer"),
    (('cameras', 2, 'image_topic'), 'cam 2/image', r"\('cam2'\): image_topic: not a valid ROS topic name"),
    (('cameras', 2, 'camera_info_topic'), '/cam0/camera_info', r"\('cam2'\): camera_info_topic: .* already used"),
    (('cameras', 3, 'name'), 'cam1', r"cameras\[3\] \('cam1'\): name: 'cam1' already used by cameras\[1\]"),
    (('cameras', 3, 'name'), '3cam', r"cameras\[3\]: name: expected an identifier"),
    (('cameras', 0, 'world_from_camera', 'rotation'), [0.0, 0.0, 0.5, 0.5],
     r"\('cam0'\): world_from_camera\.rotation: quaternion .* unit norm"),
    (('cameras', 0, 'world_from_camera', 'translation'), [0.0, float('nan'), 0.0],
     r"\('cam0'\): world_from_camera\.translation\[1\]: not finite"),
    (('cameras', 0, 'world_from_camera', 'translation'), _DELETE, r'world_from_camera\.translation: missing'),
    (('cameras', 0, 'distortion'), [0.0], r"\('cam0'\): unknown field\(s\) \['distortion'\]"),
])
def test_validation_names_camera_and_field(calib_doc, path, value, expected):
    doc = _mutate(calib_doc, path, value)
    with pytest.raises(CalibrationError, match=expected) as info:
        parse_calibration(doc, 'calib.yaml')
    assert str(info.value).startswith('calib.yaml: ')


def test_file_errors(tmp_path):
    with pytest.raises(CalibrationError, match='cannot read calibration'):
        load_calibration(tmp_path / 'nope.yaml')
    bad = tmp_path / 'bad.yaml'
    bad.write_text('cameras: [\n')
    with pytest.raises(CalibrationError, match='not valid YAML'):
        load_calibration(bad)
    bad.write_text(yaml.safe_dump([1, 2]))
    with pytest.raises(CalibrationError, match='expected a mapping'):
        load_calibration(bad)


def test_quaternion_rounding_is_tolerated(calib_doc):
    q = np.array(calib_doc['cameras'][0]['world_from_camera']['rotation']) * (1 + 5e-4)
    doc = _mutate(calib_doc, ('cameras', 0, 'world_from_camera', 'rotation'), q.tolist())
    R = parse_calibration(doc).cameras[0].world_from_camera[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_camera_info_check(calib_doc):
    cam = parse_calibration(calib_doc).cameras[2]
    k = cam.K.reshape(-1).tolist()
    assert camera_info_problems(cam, 64, 48, k, [0.0] * 5) == []
    check_camera_info(cam, 64, 48, k)
    assert camera_info_problems(cam, 64, 48, np.array(k) + 5e-4) == []     # within k_tolerance

    problems = camera_info_problems(cam, 640, 480, k)
    assert problems == ['size 640x480 != calibration 64x48']
    k_bad = list(k)
    k_bad[2] += 1.0
    (p,) = camera_info_problems(cam, 64, 48, k_bad)
    assert p.startswith('K ') and 'max difference 1' in p
    (p,) = camera_info_problems(cam, 64, 48, k, [0.1, 0, 0, 0, 0])
    assert 'distortion' in p
    assert 'expected 9' in camera_info_problems(cam, 64, 48, k[:4])[0]

    with pytest.raises(CameraInfoMismatch, match=r"camera 'cam2' \(/cam2/camera_info\).*size 32x48 != calibration"):
        check_camera_info(cam, 32, 48, k_bad)
