"""Reading cell bags back as time-aligned multi-view frames (the model package's data source).

Works the same on datagen bags and live recordings. The MCAP files are streamed record by record
(``mcap``'s stream reader, messages decoded with the ``rosbags`` type store), so a truncated or
corrupt bag still yields every frame before the damage: ``load_episode`` raises ``CorruptBagError``
naming the file and what was readable, with those frames in ``error.partial``; or, with
``strict=False``, returns them with the problem listed in ``Episode.problems``.
"""

from __future__ import annotations

import bisect
import io
import struct
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from mcap.opcode import Opcode
from mcap.reader import breakup_chunk
from mcap.records import Channel, Chunk, Footer, McapRecord, Message, Schema
from mcap.stream_reader import MAGIC_SIZE, CRCValidationError, StreamReader

from nerfdyn_common import messages as m
from nerfdyn_common.bag import CHUNK_CRC_OFFSET, FOOTER_SIZE, SIDECAR, file_crc
from nerfdyn_common.calibration import PinholeCamera, parse_calibration


class CorruptBagError(RuntimeError):
    """A bag that could not be read to its end. ``partial`` holds what was readable."""

    def __init__(self, path: Path, detail: str, partial: Episode | None = None):
        self.path = Path(path)
        self.detail = detail
        self.partial = partial
        n = len(partial.frames) if partial else 0
        msgs = sum(partial.topic_counts.values()) if partial else 0
        super().__init__(f'{path}: {detail}; readable before the damage: {msgs} messages, {n} complete frames')


@dataclass
class RawMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class Frame:
    """One multi-view observation of the cell.

    Attributes:
        stamp_ns: header stamp of the reference camera's image.
        images: (V, H, W, 3) uint8 RGB, in ``camera_names`` order.
        camera_names: the V camera names.
        projections: (V, 3, 4) camera matrices ``K [R | t]`` (world to pixels).
        object_names: names of the scene's objects (label order), pusher excluded.
        pusher_name: name of the pusher (``None`` if unknown).
        object_poses: (N, 7) ground-truth [x, y, z, qx, qy, qz, qw] (sim only; ``None`` otherwise).
        pusher_pose: (7,) ground-truth pusher pose (sim only).
        command: (3,) the last ``/pusher/cmd_pose`` position at or before this frame and after the
            previous one, i.e. the push that led here (``None`` for none).
    """

    stamp_ns: int
    images: np.ndarray
    camera_names: list[str]
    projections: np.ndarray
    object_names: list[str] = field(default_factory=list)
    pusher_name: str | None = None
    object_poses: np.ndarray | None = None
    pusher_pose: np.ndarray | None = None
    command: np.ndarray | None = None


@dataclass
class Episode:
    path: Path
    frames: list[Frame]
    cameras: list[PinholeCamera]
    sidecar: dict
    scenes: list[dict]
    topic_counts: dict[str, int]
    incomplete_frames: int = 0
    problems: list[str] = field(default_factory=list)


def mcap_files(bag: Path) -> list[Path]:
    """The bag's MCAP files in order (metadata.yaml if present, else every ``*.mcap``)."""
    bag = Path(bag)
    if bag.is_file():
        return [bag]
    meta = bag / 'metadata.yaml'
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
            files = [bag / f for f in info['relative_file_paths']]
            if all(f.is_file() for f in files):
                return files
        except (yaml.YAMLError, KeyError, TypeError):
            pass
    files = sorted(bag.glob('*.mcap'))
    if not files:
        raise FileNotFoundError(f'{bag}: no .mcap file in this bag directory')
    return files


def iter_messages(bag: Path, problems: list[str] | None = None) -> Iterator[RawMessage]:
    """Every message of the bag in file order. Damage ends the iteration with ``CorruptBagError``,
    unless ``problems`` is given, in which case the problem is appended there and iteration stops.
    Messages of a chunk cut short by the damage (a writer killed mid-chunk) are still yielded."""
    for path in mcap_files(bag):
        channels: dict[int, Channel] = {}
        schemas: dict[int, str] = {}
        detail: list[str] = []
        summary_read = False
        for rec in _mcap_records(path, detail):
            if isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None and detail and not summary_read:   # declared in a chunk left out: the summary repeats it
                    summary_read = True
                    summary_schemas, summary_channels = _summary_declarations(path)
                    schemas = {**summary_schemas, **schemas}
                    channels = {**summary_channels, **channels}
                    ch = channels.get(rec.channel_id)
                if ch is not None and ch.schema_id in schemas:
                    yield RawMessage(ch.topic, schemas[ch.schema_id], rec.log_time, rec.data)
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec.name
        if detail:
            if problems is None:
                raise CorruptBagError(path, detail[0])
            problems.append(detail[0])
            return


def _mcap_records(path: Path, detail: list[str]) -> Iterator[McapRecord]:
    """The file's records with chunks expanded and every CRC the writer filled in checked.

    A chunk that fails its CRC is left out whole (nothing in it can be trusted) and reading goes on
    after it; a file cut short yields what can be salvaged of its last chunk. Each problem is appended
    to ``detail``, naming the byte where the readable data ends."""
    with open(path, 'rb') as f:
        good_end, resume_at = 0, None
        footer: Footer | None = None
        while True:
            try:
                if resume_at is None:
                    records = StreamReader(f, emit_chunks=True, validate_crcs=True).records
                else:   # past a bad chunk: the data-section CRC cannot be checked from the middle
                    f.seek(resume_at)
                    records = StreamReader(f, skip_magic=True, emit_chunks=True, validate_crcs=True).records
                for rec in records:
                    if isinstance(rec, Chunk):
                        yield from breakup_chunk(rec, validate_crc=True)  # a list: all or nothing
                    else:
                        yield rec
                    good_end = f.tell()
                    footer = rec if isinstance(rec, Footer) else footer
                break
            except CRCValidationError as exc:   # a complete record whose bytes changed
                if isinstance(exc.record, Chunk):
                    end = f.tell()
                    detail.append(f'{path.name} is damaged: the chunk at bytes {good_end}-{end} fails its CRC '
                                  f'and was left out (its messages from {exc.record.message_start_time} to '
                                  f'{exc.record.message_end_time} ns); readable data ends at byte {good_end}')
                    good_end = resume_at = end
                    continue
                detail.append(f'{path.name} is damaged: the data section fails its CRC (damage outside the '
                              f'chunks, which passed theirs); readable data ends at byte {good_end}')
                return
            except Exception as exc:
                f.seek(max(good_end, MAGIC_SIZE))
                salvaged: list[McapRecord] = []
                end = good_end + _salvage_chunk(f.read(), salvaged)
                yield from salvaged
                detail.append(f'{path.name} is damaged or cut short after byte {good_end} '
                              f'({type(exc).__name__}: {exc}); readable data ends at byte {end}')
                return
        if footer is None:
            detail.append(f'{path.name} is truncated (no MCAP footer); readable data ends at byte {good_end}')
        elif footer.summary_crc:
            at = f.seek(0, io.SEEK_END) - MAGIC_SIZE - FOOTER_SIZE
            if file_crc(f, footer.summary_start, at + 25) != footer.summary_crc:
                detail.append(f'{path.name} is damaged: its summary section (bytes {footer.summary_start}-{at}) '
                              'fails its CRC; the messages before it passed their chunk CRCs')


def _summary_declarations(path: Path) -> tuple[dict[int, str], dict[int, Channel]]:
    """Schemas (id → name) and channels of the file's summary section ({} where it is unreadable)."""
    schemas: dict[int, str] = {}
    channels: dict[int, Channel] = {}
    try:
        with open(path, 'rb') as f:
            f.seek(f.seek(0, io.SEEK_END) - MAGIC_SIZE - FOOTER_SIZE + 9)
            (start,) = struct.unpack('<Q', f.read(8))
            f.seek(start)
            for rec in StreamReader(f, skip_magic=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
    except Exception:   # a damaged summary: nothing more to learn from it
        pass
    return schemas, channels


def _salvage_chunk(tail: bytes, out: list[McapRecord]) -> int:
    """Append to ``out`` the complete records of an uncompressed chunk that starts ``tail`` and is cut
    short; return the offset in ``tail`` where the last of them ends (0: nothing salvaged)."""
    if len(tail) < 45 or tail[0] != Opcode.CHUNK:
        return 0
    pos = CHUNK_CRC_OFFSET + 4     # opcode, record length, start/end time, uncompressed size, crc
    (length,) = struct.unpack_from('<Q', tail, 1)
    (n,) = struct.unpack_from('<I', tail, pos)
    compression = tail[pos + 4: pos + 4 + n]
    pos += 4 + n + 8               # compression string, records length
    if compression or 9 + length <= len(tail):
        return 0                   # compressed, or complete (then damaged, not cut short): nothing to trust
    stream = io.BytesIO(tail[pos:])
    end = 0
    try:
        for rec in StreamReader(stream, skip_magic=True).records:
            out.append(rec)
            end = pos + stream.tell()
    except Exception:
        pass
    return end


def list_topics(bag: Path) -> dict[str, str]:
    """Topic -> message type of the channels declared before the first message (all of them, for
    bags written by ``BagWriter``); a damaged file just yields what was declared before the damage."""
    topics: dict[str, str] = {}
    for path in mcap_files(bag):
        schemas: dict[int, str] = {}
        try:
            with open(path, 'rb') as f:
                for rec in StreamReader(f).records:
                    if isinstance(rec, Message):
                        break
                    if isinstance(rec, Channel):
                        topics[rec.topic] = schemas.get(rec.schema_id, '')
                    elif isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
        except Exception:
            pass
    return {t: ty for t, ty in topics.items() if ty}


def read_sidecar(bag: Path) -> dict:
    side = Path(bag) / SIDECAR
    if not side.is_file():
        return {}
    return yaml.safe_load(side.read_text()) or {}


def load_episode(bag: str | Path, strict: bool = True, slop_s: float = 0.02) -> Episode:
    """Read a bag into frames: the V images whose stamps lie within ``slop_s`` of the reference
    camera's (the calibration's first camera), with their camera matrices, ground truth and command."""
    bag = Path(bag)
    sidecar = read_sidecar(bag)
    problems: list[str] = []
    images: dict[str, list[tuple[int, np.ndarray]]] = defaultdict(list)
    gt_objects: dict[int, np.ndarray] = {}
    gt_pusher: dict[int, np.ndarray] = {}
    commands: list[tuple[int, np.ndarray]] = []
    scenes: list[dict] = []
    counts: dict[str, int] = defaultdict(int)
    infos: dict[str, object] = {}
    for raw in iter_messages(bag, problems):
        counts[raw.topic] += 1
        try:
            msg = m.deserialize(raw.data, raw.msgtype)
        except Exception as exc:
            problems.append(f'{raw.topic}: undecodable {raw.msgtype} message ({exc})')
            continue
        if raw.msgtype == m.IMAGE:
            cam = raw.topic.strip('/').split('/')[0]
            images[cam].append((m.stamp_to_ns(msg.header.stamp), m.image_to_array(msg)))
        elif raw.msgtype == m.CAMERA_INFO:
            infos[raw.topic.strip('/').split('/')[0]] = msg
        elif raw.topic == m.OBJECT_POSES_TOPIC:
            gt_objects[m.stamp_to_ns(msg.header.stamp)] = np.array([m.pose_to_array(p) for p in msg.poses])
        elif raw.topic == m.PUSHER_POSE_TOPIC:
            gt_pusher[m.stamp_to_ns(msg.header.stamp)] = m.pose_to_array(msg.pose)
        elif raw.topic == m.CMD_POSE_TOPIC:
            commands.append((m.stamp_to_ns(msg.header.stamp), m.pose_to_array(msg.pose)[:3]))
        elif raw.topic == m.SCENE_TOPIC:
            scenes.append(yaml.safe_load(msg.data))

    cameras = _cameras(sidecar, infos)
    frames, incomplete = _align(cameras, images, gt_objects, gt_pusher, sorted(commands, key=lambda c: c[0]),
                                sorted(scenes, key=lambda s: s.get('stamp_ns', 0)),
                                _table_rows(sidecar.get('object_table')), slop_s)
    episode = Episode(bag, frames, cameras, sidecar, scenes, dict(counts), incomplete, problems)
    if problems and strict:
        raise CorruptBagError(bag, '; '.join(problems), episode)
    return episode


def _cameras(sidecar: dict, infos: dict) -> list[PinholeCamera]:
    if 'calibration' in sidecar:
        return list(parse_calibration(sidecar['calibration'], 'the calibration in the nerfdyn.yaml sidecar').cameras)
    if infos:
        raise ValueError('bag has camera_info but no calibration (extrinsics) in its nerfdyn.yaml sidecar; '
                         'record with --calibration FILE')
    return []


def _table_rows(table) -> list[dict]:
    """Object-table rows from a sidecar (a list of rows, or a mapping with an ``objects`` list)."""
    if isinstance(table, dict):
        table = table.get('objects', [])
    return [row for row in table or [] if isinstance(row, dict) and 'name' in row]


def _nearest(stamps: list[int], t: int) -> int:
    i = bisect.bisect_left(stamps, t)
    best = min((j for j in (i - 1, i) if 0 <= j < len(stamps)), key=lambda j: abs(stamps[j] - t), default=-1)
    return best


def _align(cameras, images, gt_objects, gt_pusher, commands, scenes, table, slop_s):
    if not cameras:
        return [], 0
    slop = int(slop_s * 1e9)
    names = [c.name for c in cameras]
    per_cam = {n: sorted(images.get(n, []), key=lambda x: x[0]) for n in names}
    stamps = {n: [s for s, _ in per_cam[n]] for n in names}
    projections = np.stack([c.projection for c in cameras])
    obj_stamps, pusher_stamps = sorted(gt_objects), sorted(gt_pusher)
    cmd_stamps = [c[0] for c in commands]
    frames, incomplete, prev = [], 0, -1
    for t, ref_img in per_cam[names[0]]:
        views = [ref_img]
        for n in names[1:]:
            j = _nearest(stamps[n], t)
            if j < 0 or abs(stamps[n][j] - t) > slop:
                break
            views.append(per_cam[n][j][1])
        if len(views) != len(names):
            incomplete += 1
            continue
        frame = Frame(t, np.stack(views), names, projections)
        j = _nearest(obj_stamps, t)
        if j >= 0 and abs(obj_stamps[j] - t) <= slop:
            frame.object_poses = gt_objects[obj_stamps[j]]
        j = _nearest(pusher_stamps, t)
        if j >= 0 and abs(pusher_stamps[j] - t) <= slop:
            frame.pusher_pose = gt_pusher[pusher_stamps[j]]
        k = bisect.bisect_right(cmd_stamps, t) - 1
        if k >= 0 and cmd_stamps[k] > prev:
            frame.command = commands[k][1]
        scene = next((s for s in reversed(scenes) if s.get('stamp_ns', 0) <= t), scenes[0] if scenes else None)
        if scene is not None:
            frame.object_names = [o['name'] for o in scene['objects']]
            frame.pusher_name = scene['pusher']['name']
        else:  # a real cell: names and roles from the object table stored with the recording
            frame.object_names = [o['name'] for o in table if o.get('role') != 'pusher']
            frame.pusher_name = next((o['name'] for o in table if o.get('role') == 'pusher'), None)
        frames.append(frame)
        prev = t
    return frames, incomplete
