"""Bags: datagen output read back by rosbags, by the mcap library, and by our dataset reader."""

import shutil

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from nerfdyn_common import messages as m
from nerfdyn_common.dataset import CorruptBagError, iter_messages, load_episode
from nerfdyn_sim.datagen import DatagenConfig, generate


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp('data') / 'set'
    summary = generate(DatagenConfig(out=str(out), num_objects=3, episodes=2, seed=5, width=32, height=24,
                                     max_steps=12), progress=False)
    return out, summary


def _decoded(bag):
    """All messages of a bag, decoded, as comparable tuples (bytes may differ by CDR padding)."""
    rows = []
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            rows.append((conn.topic, t, repr(msg)))
    return rows


def test_round_trip_with_rosbags_and_mcap(dataset):
    out, summary = dataset
    bag = out / 'episode_00000'
    assert summary['episodes'] == 2 and summary['frames'] >= 4
    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        counts = {t: 0 for t in topics}
        for conn, _, raw in reader.messages():
            counts[conn.topic] += 1
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.msgtype == m.IMAGE:
                assert (msg.encoding, msg.width, msg.height) == ('rgb8', 32, 24)
    assert topics['/cam0/image_raw'] == m.IMAGE and topics['/pusher/cmd_pose'] == m.POSE_STAMPED
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == 'mcap'
    assert yaml.safe_load(meta['custom_data']['nerfdyn'])['source'] == 'datagen'

    # An independent reader: the mcap library itself, with its own schema/channel bookkeeping.
    mcap_counts = {}
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f)
        summary_ = reader.get_summary()
        assert summary_ is not None and summary_.statistics.message_count == sum(counts.values())
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
            mcap_counts[channel.topic] = mcap_counts.get(channel.topic, 0) + 1
            if channel.topic == '/sim/object_poses':
                poses = m.deserialize(message.data, schema.name).poses
                assert len(poses) == 3
    assert mcap_counts == {t: n for t, n in counts.items() if n}

    ep = load_episode(bag)
    n = counts['/cam0/image_raw']
    assert len(ep.frames) == n and ep.incomplete_frames == 0 and not ep.problems
    f0, f1 = ep.frames[0], ep.frames[1]
    assert f0.images.shape == (4, 24, 32, 3) and f0.projections.shape == (4, 3, 4)
    assert f0.command is None and f1.command is not None
    assert f0.object_poses.shape == (3, 7) and f0.pusher_name == 'red' and len(f0.object_names) == 3
    np.testing.assert_allclose(f1.pusher_pose[:2], f1.command[:2], atol=3e-3)
    assert np.linalg.norm(f1.command[:2] - f0.pusher_pose[:2]) <= 0.0201
    # Projections put each object's ground-truth center inside the image in at least two views.
    centers = np.c_[f0.object_poses[:, :3], np.ones(3)]
    uvw = np.einsum('vij,nj->vni', f0.projections, centers)
    uv = uvw[..., :2] / uvw[..., 2:]
    inside = ((uv >= 0) & (uv < [32, 24])).all(-1).sum(0)
    assert (inside >= 2).all()


def test_same_seed_same_bags_other_seed_other_bags(dataset, tmp_path):
    out, _ = dataset
    again = tmp_path / 'again'
    generate(DatagenConfig(out=str(again), num_objects=3, episodes=2, seed=5, width=32, height=24, max_steps=12,
                           workers=2), progress=False)
    for name in ('episode_00000', 'episode_00001'):
        assert _decoded(out / name) == _decoded(again / name)
    other = tmp_path / 'other'
    generate(DatagenConfig(out=str(other), num_objects=3, episodes=1, seed=6, width=32, height=24, max_steps=12),
             progress=False)
    assert _decoded(out / 'episode_00000') != _decoded(other / 'episode_00000')


def test_generate_refuses_to_overwrite(dataset):
    out, _ = dataset
    with pytest.raises(FileExistsError, match='episode_00000'):
        generate(DatagenConfig(out=str(out), episodes=1), progress=False)


def test_resume_refuses_kept_episodes_made_with_other_settings(dataset, tmp_path):
    """--resume keeps complete episodes only when their sidecar records the settings of this run: a set resumed
    with another seed or image size would mix two data sets under one name."""
    out, _ = dataset
    same = dict(out=str(out), num_objects=3, seed=5, width=32, height=24, max_steps=12)
    with pytest.raises(ValueError, match=r'episode_00000 was generated with other settings: seed 5 \(now 6\)'):
        generate(DatagenConfig(**{**same, 'seed': 6}, episodes=3), progress=False, resume=True)
    with pytest.raises(ValueError, match=r'width 32 \(now 64\), height 24 \(now 64\)'):
        generate(DatagenConfig(**{**same, 'width': 64, 'height': 64}, episodes=3), progress=False, resume=True)
    assert not (out / 'episode_00002').exists()                     # nothing generated by the refused runs
    copy = tmp_path / 'copy'
    shutil.copytree(out, copy)
    summary = generate(DatagenConfig(**{**same, 'out': str(copy)}, episodes=3), progress=False, resume=True)
    assert summary['kept_from_before'] == 2 and summary['episodes'] == 1 and (copy / 'episode_00002').is_dir()


def _copy_bag(dataset, tmp_path):
    src = dataset[0] / 'episode_00001'
    dst = tmp_path / 'bag'
    shutil.copytree(src, dst)
    return dst, next(dst.glob('*.mcap'))


def test_truncated_bag_names_the_file_and_keeps_earlier_frames(dataset, tmp_path):
    bag, mcap_file = _copy_bag(dataset, tmp_path)
    full = load_episode(bag)
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(CorruptBagError) as info:
        load_episode(bag)
    err = info.value
    assert mcap_file.name in str(err) and ('truncated' in str(err) or 'damaged' in str(err))
    assert 'complete frames' in str(err)
    assert err.partial is not None and 0 < len(err.partial.frames) < len(full.frames)
    for a, b in zip(err.partial.frames, full.frames, strict=False):
        np.testing.assert_array_equal(a.images, b.images)
    lenient = load_episode(bag, strict=False)
    assert len(lenient.frames) == len(err.partial.frames) and lenient.problems


def test_garbage_in_the_middle_is_reported(dataset, tmp_path):
    bag, mcap_file = _copy_bag(dataset, tmp_path)
    full = load_episode(bag)
    data = bytearray(mcap_file.read_bytes())
    cut = int(len(data) * 0.6)
    data[cut:] = b'\xff' * (len(data) - cut)
    mcap_file.write_bytes(bytes(data))
    with pytest.raises(CorruptBagError, match=mcap_file.name) as info:
        load_episode(bag)
    # this small bag is one chunk: its CRC fails, so none of it is trusted (test_bag_integrity has
    # bags of several chunks, where the others are kept)
    assert 'fails its CRC' in str(info.value) and len(info.value.partial.frames) < len(full.frames)
    problems = []
    salvaged = list(iter_messages(bag, problems))
    assert problems and len(salvaged) < sum(full.topic_counts.values())


def test_missing_bag_and_empty_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match=r'no \.mcap'):
        load_episode(tmp_path)


def test_restamp_cdr_moves_the_header_stamp_and_keeps_the_rest():
    from nerfdyn_common import messages as m

    data = m.serialize(m.pose_stamped_msg([0.1, 0.2, 0.045], 1_700_000_000_250_000_000))
    out = m.deserialize(m.restamp_cdr(data, m.POSE_STAMPED, lambda t: t + 5_000_000_000), m.POSE_STAMPED)
    assert m.stamp_to_ns(out.header.stamp) == 1_700_000_005_250_000_000 and out.header.frame_id == 'world'
    assert (out.pose.position.x, out.pose.position.y) == (0.1, 0.2)
    scene = m.serialize(m.string_msg('objects: []'))
    assert m.restamp_cdr(scene, m.STRING, lambda t: 0) == scene     # no header: unchanged
