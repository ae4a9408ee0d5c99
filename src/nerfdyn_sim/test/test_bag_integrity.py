"""Bag integrity: CRCs written by BagWriter, checked by the dataset reader, bag_info and replay's reader."""

from __future__ import annotations

import importlib
import re
import shutil
import struct
import zlib

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from rclpy.serialization import deserialize_message

from nerfdyn_common.dataset import CorruptBagError, iter_messages, load_episode
from nerfdyn_sim import bag_info
from nerfdyn_sim.datagen import DatagenConfig, generate


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """A bag of several 1 MB chunks (240 × 180 images), so damage can hit one chunk and spare others."""
    out = tmp_path_factory.mktemp('crc') / 'set'
    generate(DatagenConfig(out=str(out), num_objects=2, episodes=1, seed=3, width=240, height=180, max_steps=30),
             progress=False)
    return out / 'episode_00000'


def _copy(bag, tmp_path):
    dst = tmp_path / 'bag'
    shutil.copytree(bag, dst)
    return dst, next(dst.glob('*.mcap'))


def _chunks(path) -> list[tuple[int, int]]:
    """(start, end) byte ranges of the file's chunk records."""
    out = []
    with open(path, 'rb') as f:
        start = 8
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                out.append((start, f.tell()))
            start = f.tell()
    return out


def test_written_bags_carry_chunk_data_and_summary_crcs(bag):
    path = next(bag.glob('*.mcap'))
    chunks = _chunks(path)
    assert len(chunks) >= 3, 'the fixture needs several chunks'
    with open(path, 'rb') as f:
        records = list(StreamReader(f, emit_chunks=True, validate_crcs=True).records)   # raises on a bad CRC
    crcs = [r.uncompressed_crc for r in records if isinstance(r, Chunk)]
    assert all(crcs) and all(zlib.crc32(r.data) == r.uncompressed_crc for r in records if isinstance(r, Chunk))
    assert records[-1].summary_crc != 0
    data_end = next(r for r in records if type(r).__name__ == 'DataEnd')
    assert data_end.data_section_crc != 0
    ep = load_episode(bag)
    assert not ep.problems and len(ep.frames) >= 5


def test_a_clean_bag_opens_in_an_independent_reader_with_rclpy_deserialisation(bag):
    counts: dict[str, int] = {}
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            package, _, name = schema.name.split('/')
            cls = getattr(importlib.import_module(f'{package}.msg'), name)
            msg = deserialize_message(message.data, cls)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == '/cam0/image_raw':
                assert (msg.width, msg.height, msg.encoding) == (240, 180, 'rgb8')
    assert counts['/cam0/image_raw'] == len(load_episode(bag).frames)


@pytest.mark.parametrize('fraction', [0.1, 0.3, 0.5, 0.7, 0.9])
def test_overwritten_bytes_are_detected_and_located(bag, tmp_path, fraction, capsys):
    clean = load_episode(bag)
    copy, path = _copy(bag, tmp_path)
    data = bytearray(path.read_bytes())
    at = int(len(data) * fraction)
    data[at:at + 100] = bytes((b + 1 + i) % 256 for i, b in enumerate(data[at:at + 100]))   # every byte changed
    path.write_bytes(bytes(data))

    with pytest.raises(CorruptBagError, match=path.name) as info:
        load_episode(copy)
    message = str(info.value)
    ends = int(re.search(r'readable data ends at byte (\d+)', message).group(1))
    assert ends <= at, 'the damage is reported where the good data ends, at or before the changed bytes'
    hit = [c for c in _chunks(bag / path.name) if c[0] <= at < c[1]]
    if hit:   # damage inside a chunk: that chunk alone is left out, the frames of the others are kept
        assert 'fails its CRC' in message and ends == hit[0][0]
        partial = info.value.partial
        assert 0 < len(partial.frames) < len(clean.frames)

    problems: list[str] = []
    list(iter_messages(copy, problems))
    assert problems, 'replay reads through iter_messages: it sees the same problem'
    assert bag_info.main([str(copy)]) == 1
    assert 'DAMAGED' in capsys.readouterr().out


def test_a_truncated_bag_reports_where_its_data_ends(bag, tmp_path):
    copy, path = _copy(bag, tmp_path)
    chunks = _chunks(path)
    start, end = chunks[1]
    cut = start + (end - start) // 2
    path.write_bytes(path.read_bytes()[:cut])
    with pytest.raises(CorruptBagError) as info:
        load_episode(copy)
    ends = int(re.search(r'readable data ends at byte (\d+)', str(info.value)).group(1))
    assert start + 100 < ends <= cut, 'the salvaged records of the cut chunk count as readable'


def test_crc_fields_sit_where_the_writer_put_them(bag):
    """The CRC of the first chunk read from its fixed offset matches its records (format check)."""
    path = next(bag.glob('*.mcap'))
    start, end = _chunks(path)[0]
    raw = path.read_bytes()[start:end]
    (crc,) = struct.unpack_from('<I', raw, 33)
    with open(path, 'rb') as f:
        first = next(r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk))
    assert crc == first.uncompressed_crc == zlib.crc32(first.data)
