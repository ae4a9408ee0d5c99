#!/usr/bin/env python3
"""mask_node latency across processes: image publish -> labels received (issue 3, item 7).

Three processes on an isolated ROS graph (own domain id, localhost discovery, ROS_HOME in a temp dir):

    publisher (this script, --role publisher)  --/camN/image_raw, /camN/camera_info-->  mask_node
    mask_node (the installed executable)        --/camN/object_labels-->              this script (subscriber)

Source ``replay`` (default): the publisher renders a few 640x480 sim frames once and publishes them
at ``--rate`` Hz on four cameras, each message stamped with the wall clock just before publishing
(sim_node cannot render 640x480 at 30 Hz on this machine: ~0.37 s per set of four views). Source
``sim``: sim_node itself at ``--width``x``--height`` (stamps = its render start, so latency includes
its publishing of the four views).

Fast DDS: all processes use ``--dds-profile`` (default: config/fastdds_large_images.xml, a 32 MiB
shared-memory segment); with the defaults (512 KiB) most 640x480 frames are lost.

Latency = receive time (wall clock, same machine) - header stamp. Backlog check: the median latency
of each 10 s window, the least-squares slope of latency over the run, and the label loss rate.

    python benchmarks/perception/mask_latency.py                       # 60 s, 640x480 x 4 @ 30 Hz
    python benchmarks/perception/mask_latency.py --source sim --width 64 --height 64
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from nerfdyn_common.clean_stop import stops_cleanly

RESULTS = Path(__file__).resolve().parent / 'results'
DDS_PROFILE = (Path(__file__).resolve().parents[2] / 'src' / 'nerfdyn_perception' / 'config'
               / 'fastdds_large_images.xml')
CAMERAS = ('cam0', 'cam1', 'cam2', 'cam3')
WINDOW_S = 10.0


# ---------------------------------------------------------------------- publisher role
def run_publisher(a: argparse.Namespace) -> int:
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    from nerfdyn_perception.image_codec import color_fields
    from nerfdyn_sim.cameras import RigConfig
    from nerfdyn_sim.cell import CellConfig, PushingCell

    frames = []
    with PushingCell(CellConfig(), RigConfig(width=a.width, height=a.height)) as cell:
        cell.reset(a.seed, a.objects)
        for _ in range(a.distinct_frames):
            frames.append(cell.render())
            cmd = cell.pusher_target.copy()
            cmd[:2] += -np.sign(cmd[:2]) * 0.014
            cell.command_pusher(cmd)
        cams = cell.cameras
    rclpy.init()
    node = rclpy.create_node('latency_publisher')
    img_pubs = [node.create_publisher(Image, f'/{c}/image_raw', qos_profile_sensor_data) for c in CAMERAS]
    info_pubs = [node.create_publisher(CameraInfo, f'/{c}/camera_info', qos_profile_sensor_data) for c in CAMERAS]
    msgs = [[Image(**color_fields(f[v], 'rgb8')) for v in range(len(CAMERAS))] for f in frames]
    for fm in msgs:
        for v, m in enumerate(fm):
            m.header.frame_id = f'{CAMERAS[v]}_optical_frame'
    infos = [CameraInfo(width=c.width, height=c.height, k=c.K.reshape(-1).tolist(), d=[0.0] * 5,
                        distortion_model='plumb_bob') for c in cams]
    print('publisher ready', flush=True)
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    period = 1.0 / a.rate
    published, late, pub_ms = 0, 0, []
    t_next = time.monotonic()
    while not stop:
        t_next += period
        fm = msgs[published % len(msgs)]
        stamp = node.get_clock().now().to_msg()
        t0 = time.perf_counter()
        for v in range(len(CAMERAS)):
            fm[v].header.stamp = stamp
            img_pubs[v].publish(fm[v])
            infos[v].header.stamp = stamp
            info_pubs[v].publish(infos[v])
        pub_ms.append((time.perf_counter() - t0) * 1e3)
        published += 1
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            late += 1
            t_next = time.monotonic()   # do not try to catch up: that would burst
    print('PUBLISHER ' + json.dumps({'sets_published': published, 'late_ticks': late,
                                     'publish_ms_per_set_median': float(np.median(pub_ms)) if pub_ms else None}),
          flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


# ---------------------------------------------------------------------- orchestration
def _cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return float('nan')


def _group_cpu_seconds(pgid: int) -> float:
    total = 0.0
    for d in Path('/proc').iterdir():
        if d.name.isdigit():
            try:
                if os.getpgid(int(d.name)) == pgid:
                    total += _cpu_seconds(int(d.name))
            except (ProcessLookupError, PermissionError):
                pass
    return total


def _executable(package: str, name: str) -> str:
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix(package)) / 'lib' / package / name)


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)


def _wait_for(path: Path, text: str, proc: subprocess.Popen, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and text in path.read_text(errors='replace'):
            return
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    raise RuntimeError(f'{text!r} not seen in {path} within {timeout} s:\n{path.read_text(errors="replace")}')


def _stats(lat_ms: np.ndarray) -> dict:
    if lat_ms.size == 0:
        return {'n': 0}
    return {'n': int(lat_ms.size), 'median_ms': round(float(np.median(lat_ms)), 3),
            'mean_ms': round(float(lat_ms.mean()), 3), 'p90_ms': round(float(np.percentile(lat_ms, 90)), 3),
            'p99_ms': round(float(np.percentile(lat_ms, 99)), 3), 'max_ms': round(float(lat_ms.max()), 3),
            'min_ms': round(float(lat_ms.min()), 3)}


def run_benchmark(a: argparse.Namespace) -> int:
    load_start = round(os.getloadavg()[0], 2)
    tmp = Path(tempfile.mkdtemp(prefix='mask_latency_'))
    ros_home = tmp / 'ros_home'
    domain = 1 + (os.getpid() * 7 + 31) % 101
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_HOME=str(ros_home), PYTHONUNBUFFERED='1', RCUTILS_LOGGING_BUFFERED_STREAM='0')
    if a.dds_profile != 'none':
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(Path(a.dds_profile).resolve())
    else:
        env.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
    keys = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_HOME', 'FASTRTPS_DEFAULT_PROFILES_FILE')
    os.environ.update({k: env[k] for k in keys if k in env})   # this process subscribes in the same graph
    calib = ros_home / 'nerfdyn' / 'calibration.yaml'
    procs: dict[str, subprocess.Popen] = {}
    logs = {}

    def start(name: str, cmd: list[str]) -> subprocess.Popen:
        logs[name] = tmp / f'{name}.log'
        procs[name] = subprocess.Popen(cmd, env=env, stdout=open(logs[name], 'wb'),  # noqa: SIM115
                                       stderr=subprocess.STDOUT, start_new_session=True, cwd=tmp)
        return procs[name]

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    try:
        if a.source == 'replay':
            from nerfdyn_common.calibration import write_calibration
            from nerfdyn_sim.cameras import RigConfig, side_view_rig

            write_calibration(calib, side_view_rig(RigConfig(width=a.width, height=a.height)))
            src = start('publisher', [sys.executable, __file__, '--role', 'publisher', '--rate', str(a.rate),
                                      '--width', str(a.width), '--height', str(a.height), '--seed', str(a.seed),
                                      '--objects', str(a.objects), '--distinct-frames', str(a.distinct_frames)])
            _wait_for(logs['publisher'], 'publisher ready', src, 120)
        else:
            src = start('sim_node', [_executable('nerfdyn_sim', 'sim_node'), '--ros-args', '-p', f'rate_hz:={a.rate}',
                                     '-p', f'image_width:={a.width}', '-p', f'image_height:={a.height}',
                                     '-p', f'num_objects:={a.objects}', '-p', f'seed:={a.seed}'])
            _wait_for(logs['sim_node'], 'cell ready', src, 60)
        mask = start('mask_node', [_executable('nerfdyn_perception', 'mask_node'), '--ros-args',
                                   '-p', f'calibration_path:={calib}',
                                   '-p', f'morphology_kernel:={a.morphology_kernel}'])
        _wait_for(logs['mask_node'], 'mask_node ready', mask, 60)

        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=domain)
        node = rclpy.create_node('latency_subscriber', context=ctx)
        rec: list[tuple[int, int, int]] = []   # (camera index, stamp ns, receive ns)
        for i, c in enumerate(CAMERAS):
            node.create_subscription(
                Image, f'/{c}/object_labels',
                lambda m, i=i: rec.append((i, m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                                           time.time_ns())), qos_profile_sensor_data)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 30
        while time.monotonic() < end and len(rec) < 8:
            ex.spin_once(timeout_sec=0.05)
        if len(rec) < 8:
            raise RuntimeError(f'no labels within 30 s; mask_node log:\n{logs["mask_node"].read_text()}')
        warm_end = time.monotonic() + a.warmup
        while time.monotonic() < warm_end:
            ex.spin_once(timeout_sec=0.05)
        rec.clear()
        cpu0 = {n: _group_cpu_seconds(p.pid) for n, p in procs.items()}
        self_cpu0 = time.process_time()
        t_start_ns = time.time_ns()
        end = time.monotonic() + a.duration
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        t_end_ns = time.time_ns()
        cpu = {n: round((_group_cpu_seconds(p.pid) - cpu0[n]) / a.duration, 3) for n, p in procs.items()}
        cpu['subscriber'] = round((time.process_time() - self_cpu0) / a.duration, 3)
        ex.remove_node(node)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    finally:
        for name in list(procs)[::-1]:
            _stop(procs[name])

    arr = np.array(rec, dtype=np.int64).reshape(-1, 3)
    lat = (arr[:, 2] - arr[:, 1]) / 1e6
    t_rel = (arr[:, 2] - t_start_ns) / 1e9
    windows = []
    for w0 in np.arange(0.0, a.duration, WINDOW_S):
        sel = (t_rel >= w0) & (t_rel < w0 + WINDOW_S)
        windows.append({'t0_s': float(w0), 'labels': int(sel.sum()),
                        'median_ms': round(float(np.median(lat[sel])), 3) if sel.any() else None,
                        'p99_ms': round(float(np.percentile(lat[sel], 99)), 3) if sel.any() else None})
    slope = float(np.polyfit(t_rel, lat, 1)[0]) * 60.0 if lat.size > 2 else float('nan')
    stamps = arr[:, 1]
    expected_sets = a.rate * (t_end_ns - t_start_ns) / 1e9
    per_cam = {c: int((arr[:, 0] == i).sum()) for i, c in enumerate(CAMERAS)}
    sets_complete = int(sum(1 for _, n in zip(*np.unique(stamps, return_counts=True), strict=True) if n == 4))
    pub_report = None
    if a.source == 'replay':
        for line in logs['publisher'].read_text(errors='replace').splitlines():
            if line.startswith('PUBLISHER '):
                pub_report = json.loads(line[len('PUBLISHER '):])
    medians = [w['median_ms'] for w in windows if w['median_ms'] is not None]
    backlog_growing = bool(medians and (medians[-1] - medians[0] > 5.0 or slope > 5.0))
    doc = {
        'benchmark': 'mask_latency',
        'command': ' '.join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        'target': 'median latency image publish -> labels received < 20 ms at 30 Hz x 4 cameras, no growing backlog',
        'config': {'source': a.source, 'rate_hz': a.rate, 'width': a.width, 'height': a.height,
                   'cameras': len(CAMERAS), 'duration_s': a.duration, 'warmup_s': a.warmup,
                   'morphology_kernel': a.morphology_kernel, 'objects': a.objects, 'seed': a.seed,
                   'distinct_frames': a.distinct_frames if a.source == 'replay' else None,
                   'qos': 'sensor data (best effort, depth 5) on images and labels', 'rmw': os.environ.get(
                       'RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp (default)'),
                   'fastdds_profile': env.get('FASTRTPS_DEFAULT_PROFILES_FILE', 'none (Fast DDS defaults)')},
        'machine': {'cpu_count': os.cpu_count(), 'platform': platform.platform(), 'python': platform.python_version(),
                    'load_avg_1min_at_start': load_start, 'load_avg_1min_at_end': round(os.getloadavg()[0], 2),
                    'note': a.note,
                    'cpu_cores_used': cpu},
        'latency': _stats(lat),
        'latency_windows': windows,
        'latency_slope_ms_per_min': round(slope, 3),
        'backlog_growing': backlog_growing,
        'labels_received_per_camera': per_cam,
        'frames_expected_per_camera': round(expected_sets, 1),
        'label_loss_fraction': (round(max(0.0, 1.0 - min(per_cam.values()) / expected_sets), 4)
                                if expected_sets else None),
        'complete_4_view_sets': sets_complete,
        'publisher': pub_report,
        'meets_target': bool(lat.size and np.median(lat) < 20.0 and not backlog_growing),
    }
    suffix = '' if a.dds_profile != 'none' else '_default_dds'
    out = a.out or RESULTS / f'mask_latency_{a.source}_{a.width}x{a.height}{suffix}.json'
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + '\n')
    s = doc['latency']
    print(f'{a.source} {a.width}x{a.height} x4 @ {a.rate:g} Hz for {a.duration:g} s: median {s["median_ms"]} ms, '
          f'p90 {s["p90_ms"]}, p99 {s["p99_ms"]}, max {s["max_ms"]}; window medians {medians}; slope '
          f'{slope:.3f} ms/min; loss {doc["label_loss_fraction"]}; cpu {cpu}')
    print(f'wrote {out}')
    return 0


@stops_cleanly('mask_latency')
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--role', choices=('benchmark', 'publisher'), default='benchmark', help=argparse.SUPPRESS)
    p.add_argument('--source', choices=('replay', 'sim'), default='replay')
    p.add_argument('--rate', type=float, default=30.0)
    p.add_argument('--width', type=int, default=640)
    p.add_argument('--height', type=int, default=480)
    p.add_argument('--duration', type=float, default=60.0, help='measured seconds (after the warm-up)')
    p.add_argument('--warmup', type=float, default=5.0)
    p.add_argument('--objects', type=int, default=8)
    p.add_argument('--seed', type=int, default=2)
    p.add_argument('--distinct-frames', type=int, default=4, help='replay: frames rendered and cycled')
    p.add_argument('--morphology-kernel', type=int, default=0, help='mask_node morphology_kernel (default 0 = auto)')
    p.add_argument('--dds-profile', default=str(DDS_PROFILE),
                   help="Fast DDS XML profile for all three processes (default: the package's large-image profile; "
                        "'none' = Fast DDS defaults, which lose most 640x480 frames)")
    p.add_argument('--note', default='', help='free text stored in the JSON (e.g. what else ran on the machine)')
    p.add_argument('--out', type=Path, default=None)
    a = p.parse_args(argv)
    return run_publisher(a) if a.role == 'publisher' else run_benchmark(a)


if __name__ == '__main__':
    sys.exit(main())
