"""Writing rosbag2 MCAP bags with ``rosbags`` (no rosbag2 needed).

A bag is a directory: ``metadata.yaml``, one ``<name>_0.mcap`` and our sidecar ``nerfdyn.yaml``
(calibration, object table, provenance), written when the bag is opened so that a bag whose writer
died still says which cameras it saw. The same text is also stored in the bag's ``custom_data``.

Every chunk carries the CRC-32 of its records, and the closed file the CRCs of its data and summary
sections (MCAP's integrity fields, which ``rosbags`` leaves at 0 = "not computed"), so a reader can
tell a garbled bag from a good one.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import ClassVar

import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter

from nerfdyn_common.messages import TYPESTORE, TopicSpec

SIDECAR = 'nerfdyn.yaml'
# datagen writes each bag in this folder of its set and moves it out when complete; readers skip it.
PARTIAL_DIR = '.partial'
CUSTOM_DATA_KEY = 'nerfdyn'


MAGIC_SIZE = 8
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4      # opcode, length, summary start, summary offset start, summary CRC
DATA_END_SIZE = 1 + 8 + 4            # opcode, length, data section CRC
CHUNK_CRC_OFFSET = 1 + 8 + 8 + 8 + 8  # opcode, length, start time, end time, uncompressed size


def file_crc(f, start: int, end: int, block: int = 1 << 20) -> int:
    """CRC-32 of the bytes [start, end) of an open binary file, read in blocks."""
    crc = 0
    f.seek(start)
    while start < end:
        data = f.read(min(block, end - start))
        if not data:
            raise EOFError(f'file ends at byte {start}, expected {end}')
        crc = zlib.crc32(data, crc)
        start += len(data)
    return crc


class _CrcMcapWriter(McapWriter):
    """rosbags' MCAP writer with the chunk, data-section and summary CRCs filled in."""

    def close_chunk(self) -> None:
        crc = zlib.crc32(self.chunk.bio.getbuffer())
        start = self.bio.tell()                       # the chunk record is the first thing written
        super().close_chunk()
        end = self.bio.tell()
        self.bio.seek(start + CHUNK_CRC_OFFSET)
        self.bio.write(struct.pack('<I', crc))
        self.bio.seek(end)

    def close(self, version: int, metadata: str) -> None:
        super().close(version, metadata)
        with self.path.open('r+b') as f:
            size = f.seek(0, os.SEEK_END)
            footer = size - MAGIC_SIZE - FOOTER_SIZE
            f.seek(footer + 9)
            summary_start, _ = struct.unpack('<QQ', f.read(16))
            data_end = summary_start - DATA_END_SIZE        # DataEnd sits right before the summary
            data_crc = file_crc(f, 0, data_end)
            f.seek(data_end + 9)
            f.write(struct.pack('<I', data_crc))
            summary_crc = file_crc(f, summary_start, footer + 25)
            f.seek(footer + 25)
            f.write(struct.pack('<I', summary_crc))


class _CrcWriter(Writer):
    STORAGE_PLUGINS: ClassVar = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _CrcMcapWriter}


class BagWriter:
    """Append serialized messages to a new MCAP bag.

    Usage::

        with BagWriter(path, topics, sidecar={'calibration': {...}}) as bag:
            bag.write('/cam0/image_raw', stamp_ns, cdr_bytes)
    """

    def __init__(self, path: str | os.PathLike, topics: list[TopicSpec], sidecar: dict | None = None):
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f'{self.path} exists already; refusing to overwrite a bag')
        self._writer = _CrcWriter(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections = {}
        self.counts: dict[str, int] = {}
        for t in topics:
            self.add_topic(t)
        sidecar_text = yaml.safe_dump(sidecar or {}, sort_keys=False)
        (self.path / SIDECAR).write_text(sidecar_text)
        self._writer.set_custom_data(CUSTOM_DATA_KEY, sidecar_text)
        self._closed = False

    def add_topic(self, topic: TopicSpec) -> None:
        if topic.name in self._connections:
            return
        self._connections[topic.name] = self._writer.add_connection(topic.name, topic.msgtype, typestore=TYPESTORE)
        self.counts[topic.name] = 0

    def write(self, topic: str, stamp_ns: int, data: bytes | memoryview) -> None:
        self._writer.write(self._connections[topic], int(stamp_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Flush the last chunk and write the MCAP summary and metadata.yaml (idempotent)."""
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
