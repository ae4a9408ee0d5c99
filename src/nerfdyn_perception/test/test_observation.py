"""The approximate-time synchronizer and multi-view observations."""

from __future__ import annotations

import numpy as np
import pytest

from nerfdyn_common.calibration import calibration_dict, parse_calibration
from nerfdyn_perception.masks import load_object_table
from nerfdyn_perception.observation import ApproximateTimeSynchronizer, MultiViewObservation, ObservationSynchronizer
from nerfdyn_sim.cameras import RigConfig, side_view_rig

MS = 1_000_000
STREAMS = ('a', 'b', 'c')


def _push_all(sync, events):
    """events: (stream, stamp) pairs in arrival order -> list of matched stamp dicts."""
    out = []
    for stream, t in events:
        m = sync.push(stream, t, f'{stream}@{t}')
        if m is not None:
            assert m.items == {s: f'{s}@{ts}' for s, ts in m.stamps_ns.items()}
            out.append(m.stamps_ns)
    return out


def test_in_order_streams_match_frame_by_frame():
    sync = ApproximateTimeSynchronizer(STREAMS, slop_ns=5 * MS)
    events = [(s, 100 * MS * k + j * MS) for k in range(5) for j, s in enumerate(STREAMS)]
    matches = _push_all(sync, events)
    assert [m['a'] for m in matches] == [100 * MS * k for k in range(5)]
    assert all(max(m.values()) - min(m.values()) == 2 * MS for m in matches)
    assert sync.stats.matched == 5 and all(sync.queued(s) == 0 for s in STREAMS)


def test_out_of_order_arrival_within_and_across_streams():
    sync = ApproximateTimeSynchronizer(STREAMS, slop_ns=1 * MS, queue_size=5)
    # frame 200 of 'a' arrives before frame 100 of 'a'; 'c' delivers its frames last, newest first.
    events = [('a', 200 * MS), ('b', 100 * MS), ('a', 100 * MS), ('b', 200 * MS), ('c', 200 * MS), ('c', 100 * MS)]
    matches = _push_all(sync, events)
    # 'c'@200 completes frame 200 first; frame 100 then is older than the emitted set: dropped as late.
    assert matches == [{'a': 200 * MS, 'b': 200 * MS, 'c': 200 * MS}]
    assert sync.stats.dropped_late == 1 and sync.stats.dropped_stale == 2

    sync = ApproximateTimeSynchronizer(STREAMS, slop_ns=1 * MS)
    events = [('c', 100 * MS), ('a', 200 * MS), ('b', 100 * MS), ('a', 100 * MS), ('b', 200 * MS), ('c', 200 * MS)]
    assert _push_all(sync, events) == [{s: 100 * MS for s in STREAMS}, {s: 200 * MS for s in STREAMS}]


def test_slop_edge_is_inclusive():
    slop = 10 * MS
    sync = ApproximateTimeSynchronizer(('a', 'b'), slop_ns=slop)
    assert _push_all(sync, [('a', 0), ('b', slop)]) == [{'a': 0, 'b': slop}]
    sync = ApproximateTimeSynchronizer(('a', 'b'), slop_ns=slop)
    assert _push_all(sync, [('a', 0), ('b', slop + 1)]) == []
    # a later 'a' within the slop of the waiting 'b' completes the pair
    assert _push_all(sync, [('a', 2 * slop)]) == [{'a': 2 * slop, 'b': slop + 1}]
    sync = ApproximateTimeSynchronizer(('a', 'b'), slop_ns=0)
    assert _push_all(sync, [('a', 5), ('b', 6), ('b', 5)]) == [{'a': 5, 'b': 5}]


def test_set_spread_is_bounded_by_the_slop_not_pairwise():
    # b and c are each within the slop of a, but 2 slops apart: no set.
    sync = ApproximateTimeSynchronizer(STREAMS, slop_ns=10)
    assert _push_all(sync, [('b', 90), ('c', 110), ('a', 100)]) == []
    assert _push_all(sync, [('c', 95)]) == [{'a': 100, 'b': 90, 'c': 95}]


def test_smallest_spread_set_wins():
    sync = ApproximateTimeSynchronizer(('a', 'b'), slop_ns=50)
    assert _push_all(sync, [('b', 100), ('b', 130), ('b', 160), ('a', 135)]) == [{'a': 135, 'b': 130}]
    assert sync.queued('b') == 1        # 100 was consumed as stale, 160 still waits
    assert sync.stats.dropped_stale == 1


def test_missing_stream_blocks_nothing_and_memory_stays_bounded():
    sync = ApproximateTimeSynchronizer(STREAMS, slop_ns=1 * MS, queue_size=4)
    events = [(s, 100 * MS * k) for k in range(50) for s in ('a', 'b')]   # 'c' is silent
    assert _push_all(sync, events) == []
    assert sync.queued('a') == 4 and sync.queued('b') == 4 and sync.queued('c') == 0
    assert sync.stats.dropped_overflow == 2 * (50 - 4)
    # 'c' comes back: the newest frame still queued on a and b matches at once; the old one is gone.
    assert _push_all(sync, [('c', 100 * MS * 49)]) == [{s: 100 * MS * 49 for s in STREAMS}]
    assert _push_all(sync, [('c', 100 * MS * 10)]) == []
    assert sync.stats.dropped_late == 1


def test_new_item_older_than_a_full_queue_is_dropped():
    sync = ApproximateTimeSynchronizer(('a', 'b'), slop_ns=0, queue_size=2)
    assert _push_all(sync, [('a', 10), ('a', 20), ('b', 5), ('b', 6), ('b', 1)]) == []
    assert sync.queued('b') == 2 and sync.stats.dropped_overflow == 1


def test_duplicates_replace_and_bad_arguments_raise():
    sync = ApproximateTimeSynchronizer(('a', 'b'), slop_ns=0)
    sync.push('a', 7, 'old')
    m = sync.push('a', 7, 'new') or sync.push('b', 7, 'b')
    assert m.items == {'a': 'new', 'b': 'b'} and sync.stats.duplicates == 1
    with pytest.raises(KeyError, match='unknown stream'):
        sync.push('z', 1, None)
    for kwargs in ({'streams': []}, {'streams': ['a', 'a']}, {'streams': ['a'], 'slop_ns': -1},
                   {'streams': ['a'], 'queue_size': 0}):
        with pytest.raises(ValueError):
            ApproximateTimeSynchronizer(**{'slop_ns': 0, **kwargs})


# ---------------------------------------------------------------------- observations
@pytest.fixture(scope='module')
def calibration():
    return parse_calibration(calibration_dict(side_view_rig(RigConfig(width=16, height=12))))


def test_observation_synchronizer_assembles_views(calibration):
    table = load_object_table()
    sync = ObservationSynchronizer(calibration, table, slop_ns=2 * MS)
    rng = np.random.default_rng(1)
    images = rng.integers(0, 256, size=(4, 12, 16, 3), dtype=np.uint8)
    labels = rng.integers(0, 11, size=(4, 12, 16), dtype=np.uint8)
    obs = None
    order = [(v, kind) for kind in ('labels', 'image') for v in (3, 1, 0, 2)]
    for i, (v, kind) in enumerate(order):
        stamp = 1000 * MS + v * MS // 2
        add = sync.add_labels if kind == 'labels' else sync.add_image
        obs = add(calibration.names[v], stamp, labels[v] if kind == 'labels' else images[v])
        assert (obs is None) == (i < len(order) - 1)
    assert isinstance(obs, MultiViewObservation)
    assert obs.num_views == 4 and obs.image_size == (16, 12)
    np.testing.assert_array_equal(obs.images, images)
    np.testing.assert_array_equal(obs.labels, labels)
    np.testing.assert_allclose(obs.projections, calibration.projections())
    assert obs.camera_names == calibration.names
    assert obs.object_names == table.names and obs.pusher_label == 1
    assert obs.stamp_ns == 1000 * MS + 3 * MS // 2
    assert obs.view_stamps_ns == tuple(1000 * MS + v * MS // 2 for v in range(4))
    assert obs.label_of('cyan') == table.label_of('cyan')
    assert obs.visible_labels() == sorted(set(np.unique(labels)) - {0})
    with pytest.raises(ValueError, match=r"image of camera 'cam0': shape \(12, 15, 3\)"):
        sync.add_image('cam0', 0, images[0, :, :15])


def test_observation_validates_shapes(calibration):
    P = calibration.projections()
    ok = dict(stamp_ns=0, images=np.zeros((4, 2, 3, 3), np.uint8), labels=np.zeros((4, 2, 3), np.uint8),
              projections=P, camera_names=calibration.names, object_names=('red',), object_roles=('pusher',))
    MultiViewObservation(**ok)
    for change, msg in [({'labels': np.zeros((4, 2, 2), np.uint8)}, 'labels'),
                        ({'images': np.zeros((4, 2, 3, 3), np.float32)}, 'images'),
                        ({'projections': P[:3]}, 'projections'),
                        ({'camera_names': ('a',)}, 'camera names'),
                        ({'object_roles': ('hand',)}, 'roles'),
                        ({'view_stamps_ns': (1, 2)}, 'view stamps')]:
        with pytest.raises(ValueError, match=msg):
            MultiViewObservation(**{**ok, **change})


def test_a_jump_back_in_time_restarts_the_synchronizer_once():
    s = 1_000_000_000
    sync = ApproximateTimeSynchronizer(['a', 'b'], slop_ns=0, jump_tolerance_ns=s)
    for t in range(1, 4):
        sync.push('a', t * s, t)
        assert sync.push('b', t * s, t) is not None
    # the bag starts over: without the jump handling every later item would be dropped as late
    assert sync.push('a', s, 'a1') is None
    assert sync.push('b', 3 * s, 'late') is None          # in flight from the first pass
    match = sync.push('b', s, 'b1')
    assert match is not None and match.items == {'a': 'a1', 'b': 'b1'}
    assert sync.stats.time_jumps == 1 and sync.stats.dropped_leftover == 1 and sync.stats.dropped_late == 0
    for t in range(2, 4):
        sync.push('a', t * s, t)
        assert sync.push('b', t * s, t) is not None
    assert sync.stats.matched == 6 and sync.stats.time_jumps == 1
    assert not sync.clock_jumped(3 * s)                   # the stamps are on the clock's time line
    assert sync.clock_jumped(0) and sync.stats.time_jumps == 2 and sync.queued('a') == 0
    sync.push('a', 0, 'a0')
    assert sync.push('b', 0, 'b0') is not None
    # without a tolerance (the default) a step back stays late
    plain = ApproximateTimeSynchronizer(['a'], slop_ns=0)
    plain.push('a', 3 * s, 0)
    assert plain.push('a', s, 1) is None and plain.stats.dropped_late == 1
