"""Writing rosbag2 MCAP bags with ``rosbags`` (no rosbag2 needed).

A bag is a directory: ``metadata.yaml``, one ``<name>_0.mcap`` and our sidecar ``nerfdyn.yaml``
(calibration, object table, provenance), written when the bag is opened so that a bag whose writer
died still says which cameras it saw. The same text is also stored in the bag's ``custom_data``.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml
from rosbags.rosbag2 import StoragePlugin, Writer

from nerfdyn_sim.messages import TYPESTORE, TopicSpec

SIDECAR = 'nerfdyn.yaml'
CUSTOM_DATA_KEY = 'nerfdyn'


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
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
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
