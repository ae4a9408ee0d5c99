"""Image message decoding (all accepted encodings, padded rows, rejections) and node counters."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from nerfdyn_common.status import ERROR, OK, WARN, RateLimiter
from nerfdyn_perception.image_codec import (
    BAD_DATA,
    BAD_ENCODING,
    BAD_SIZE,
    ImageRejected,
    color_fields,
    decode_color,
    decode_labels,
    encode_rgb,
    label_fields,
)
from nerfdyn_perception.node_stats import CameraStats

RGB = np.random.default_rng(0).integers(0, 256, size=(5, 7, 3), dtype=np.uint8)


def _msg(**fields):
    return SimpleNamespace(**fields)


@pytest.mark.parametrize('encoding', ['rgb8', 'bgr8', 'rgba8', 'bgra8'])
@pytest.mark.parametrize('pad', [0, 3])
def test_accepted_encodings_decode_to_rgb(encoding, pad):
    px = encode_rgb(RGB, encoding)
    f = color_fields(px, encoding)
    if pad:   # drivers may pad rows: step > width * channels
        rows = np.concatenate([px.reshape(5, -1), np.zeros((5, pad), np.uint8)], axis=1)
        f.update(step=f['step'] + pad, data=rows.tobytes())
    img = decode_color(_msg(**f), expected_size=(7, 5))
    np.testing.assert_array_equal(img.rgb(), RGB)
    assert img.order == ('bgr' if encoding.startswith('bgr') else 'rgb')
    assert img.pixels.shape == (5, 7, 4 if encoding.endswith('a8') else 3)


def test_array_data_is_decoded_without_copy():
    import array

    f = color_fields(RGB, 'rgb8')
    data = array.array('B', f['data'])     # what rclpy messages hold
    img = decode_color(_msg(**{**f, 'data': data}))
    data[0] = (int(RGB[0, 0, 0]) + 1) % 256
    assert img.pixels[0, 0, 0] == data[0]


@pytest.mark.parametrize(('change', 'reason'), [
    ({'encoding': 'mono8'}, BAD_ENCODING),
    ({'encoding': '16UC1'}, BAD_ENCODING),
    ({'encoding': 'rgb16'}, BAD_ENCODING),
    ({'encoding': 'yuv422'}, BAD_ENCODING),
    ({'encoding': 'RGB8'}, BAD_ENCODING),
    ({'width': 6, 'step': 18}, BAD_SIZE),
    ({'height': 4}, BAD_SIZE),
    ({'step': 20}, BAD_DATA),
    ({'data': b'\x00' * 100}, BAD_DATA),
])
def test_rejections_carry_a_reason(change, reason):
    f = {**color_fields(RGB, 'rgb8'), **change}
    with pytest.raises(ImageRejected) as info:
        decode_color(_msg(**f), expected_size=(7, 5))
    assert info.value.reason == reason


def test_label_round_trip():
    labels = np.arange(35, dtype=np.uint8).reshape(5, 7)
    f = label_fields(labels)
    assert f['encoding'] == 'mono8' and f['step'] == 7
    np.testing.assert_array_equal(decode_labels(_msg(**f)), labels)
    with pytest.raises(ImageRejected, match='mono8'):
        decode_labels(_msg(**{**f, 'encoding': 'rgb8'}))
    with pytest.raises(ValueError):
        label_fields(labels.astype(np.int32))


def test_rate_limiter_counts_suppressed_events():
    lim = RateLimiter(period_s=5.0)
    assert lim.allow('k', 0.0) == (True, 0)
    assert lim.allow('k', 1.0) == (False, 0)
    assert lim.allow('other', 1.0) == (True, 0)
    assert lim.allow('k', 4.9) == (False, 0)
    assert lim.allow('k', 5.0) == (True, 2)
    assert lim.allow('k', 11.0) == (True, 0)


def test_camera_stats_levels():
    st = CameraStats()
    assert st.report(1.0)[:2] == (WARN, 'no images')
    st.record_published(5, 2.0)
    st.record_published(6, 4.0)
    level, message, values = st.report(2.0)
    assert level == OK and '1.0 Hz' in message
    assert values['published'] == '2' and values['mean_ms'] == '3.000' and values['max_ms'] == '4.000'
    assert values['last_stamp_ns'] == '6'
    st.record_rejected(BAD_SIZE)
    level, message, values = st.report(1.0)
    assert level == WARN and '1 images rejected' in message and values['rejected_size'] == '1'
    assert values['received'] == '3'
    st.camera_info, st.camera_info_ok = 'size 1x1 != calibration 7x5', False
    assert st.report(1.0)[0] == ERROR


# ---------------------------------------------------------------------- CDR fast path
@pytest.mark.parametrize('frame_id', ['', 'a', 'cam0_optical_frame', 'xyz'])
@pytest.mark.parametrize('encoding', ['rgb8', 'bgra8', 'mono8', '16UC1'])
def test_cdr_parse_matches_rclpy(frame_id, encoding):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    from nerfdyn_perception.image_codec import label_image_cdr, parse_image_cdr

    msg = Image(height=5, width=7, encoding=encoding, is_bigendian=1, step=29, data=bytes(range(145)))
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = -3, 999_999_999
    raw = parse_image_cdr(serialize_message(msg))
    assert (raw.stamp_sec, raw.stamp_nanosec, raw.frame_id) == (-3, 999_999_999, frame_id)
    assert (raw.height, raw.width, raw.encoding, raw.is_bigendian, raw.step) == (5, 7, encoding, 1, 29)
    assert bytes(raw.data) == bytes(range(145))

    labels = np.arange(35, dtype=np.uint8).reshape(5, 7)
    out = deserialize_message(label_image_cdr(raw, labels), Image)
    assert out.header == msg.header
    assert (out.height, out.width, out.encoding, out.is_bigendian, out.step) == (5, 7, 'mono8', 0, 7)
    np.testing.assert_array_equal(decode_labels(out), labels)


def test_cdr_parse_of_sim_bytes_and_big_endian():
    from nerfdyn_common import messages as m
    from nerfdyn_perception.image_codec import label_image_cdr, parse_image_cdr

    data = m.serialize(m.image_msg(RGB, 1_500_000_000_123, 'cam3_optical_frame'))   # rosbags' CDR (sim_node's)
    raw = parse_image_cdr(data)
    assert raw.stamp_ns == 1_500_000_000_123 and raw.frame_id == 'cam3_optical_frame'
    np.testing.assert_array_equal(decode_color(raw).rgb(), RGB)
    back = m.deserialize(label_image_cdr(raw, RGB[..., 0].copy()), m.IMAGE)
    assert back.header.frame_id == 'cam3_optical_frame' and back.encoding == 'mono8'
    np.testing.assert_array_equal(decode_labels(back), RGB[..., 0])

    # the same message, big-endian CDR
    be = bytes(m.TYPESTORE.serialize_cdr(m.image_msg(RGB, 7, 'f'), m.IMAGE, little_endian=False))
    raw = parse_image_cdr(be)
    assert not raw.little_endian and raw.stamp_ns == 7 and raw.frame_id == 'f'
    np.testing.assert_array_equal(decode_color(raw).rgb(), RGB)
    back = m.TYPESTORE.deserialize_cdr(label_image_cdr(raw, RGB[..., 1].copy()), m.IMAGE)
    np.testing.assert_array_equal(decode_labels(back), RGB[..., 1])


@pytest.mark.parametrize('cut', [3, 10, 40, -1])
def test_cdr_parse_rejects_truncated_bytes(cut):
    from nerfdyn_common import messages as m
    from nerfdyn_perception.image_codec import parse_image_cdr

    data = m.serialize(m.image_msg(RGB, 5, 'cam0'))
    with pytest.raises(ImageRejected) as info:
        parse_image_cdr(data[:cut])
    assert info.value.reason == BAD_DATA
    with pytest.raises(ImageRejected, match='not a CDR'):
        parse_image_cdr(b'\x00\x07\x00\x00' + data[4:])
