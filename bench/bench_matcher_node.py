"""Do the matcher and calibrator nodes keep up with 4 cameras x 120 (or 240) Hz of centroids?

The live graph as ``mocap-calib live`` runs it: the matcher and (unless
``--no-calibrator``) the calibrator as processes of their own, with
``config/paper4.yaml``'s parameters (live synchroniser: 50 ms, 16 open frames); the
calibrator (its ``output_dir`` in a fresh temporary folder) is started in ``wand-only``
mode with a frame target above the run's frames, so it collects the whole run (its raw
blobs and matched frames) and never optimises. This process publishes a latched truth
rig and then a simulated wand take's ``MarkerObservations`` at the camera rate against
absolute deadlines (the messages are built before the clock starts: a camera does not
pay for our conversion), and counts the ``MatchedFrame`` it receives.

It prints, for the sending window and the drain after it (at most 10 s):

* the sender: frames sent, its actual rate, the worst lateness against the deadlines and
  its thread CPU per rig frame (whether the bench itself keeps up);
* the matcher: MatchedFrame published (received here) of the frames sent, the centroid
  messages its counters say never came (``lost``: gaps in each camera's frame_index) and
  its synchroniser counts (both as of its last ``/diagnostics`` status, once a second);
* per camera topic, the messages sent and those each node's callbacks took (its
  ``/mocap/progress``): a node takes from its DDS reader directly, with no queue of its
  own, so what is missing was lost in the middleware or the reader's history (depth
  ``ros/intake.STREAM_DEPTH``; ``--sender-depth`` sets the bench writers');
* the calibrator: the matched frames and marker messages its callbacks took (its
  ``/mocap/progress``);
* per node, CPU per rig frame (user + system time of the whole process from
  ``/proc/<pid>/stat``, every thread of it, over the window), per MatchedFrame published
  and per message its callbacks took (its ``/mocap/progress``: a figure that frames lost
  to a starved node do not inflate) and the cores that rate needs, beside the budget:
  2 cores / rate; and its busiest thread's CPU per message taken (the stream intake,
  ``/proc/<pid>/task``: one thread, so on a loaded machine it is what a node can get of
  one core that bounds it, not the process total);
* per segment of the sending window (``--segment-s``, 5 s), each node's CPU per message
  taken, process and busiest thread: whether it grows with the run's length;
* with ``--visualizer``, the visualizer node too (``mocap-calib live`` starts it): its
  CPU, and the frames per camera its ``/diagnostics`` counted (it has no progress);
* the load average at the start and the end (the machine is shared: drops at a high
  load are the machine's; CPU per frame is about the same at any load).

Exit 0 when every frame was published (the temporary folder is removed), else 1 (it is
kept, with each node's log). A run longer than ``--take-frames`` replays the simulated
take again with new stamps.

    ./run python bench/bench_matcher_node.py [--seconds 10] [--rate-hz 120]
    ./run python bench/bench_matcher_node.py --rate-hz 240 --seconds 5
    ./run python bench/bench_matcher_node.py --seconds 1800   # 30 min: memory stays flat
    ./run python bench/bench_matcher_node.py --rate-hz 240 --src /tmp/base  # the baseline
    ./run python bench/bench_matcher_node.py --rate-hz 240 --seconds 30 --visualizer
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import mocap_calib_msgs.msg as msgs
import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from mocap_calib_msgs.srv import StartCalibration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from mocap_calib.io import messages
from mocap_calib.lab.simulate import SimConfig, simulate_session
from mocap_calib.ros import conversions as conv
from mocap_calib.ros import progress as prog

ROOT = Path(__file__).resolve().parents[1]
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
TICKS = os.sysconf('SC_CLK_TCK')


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (all its threads)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def thread_cpu_s(pid: int) -> dict[int, float]:
    """User + system CPU seconds of each thread of process ``pid`` so far."""
    out = {}
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            fields = (task / 'stat').read_text().rsplit(')', 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        out[int(task.name)] = (int(fields[11]) + int(fields[12])) / TICKS
    return out


def thread_names(pid: int) -> dict[int, str]:
    """The name of each thread of process ``pid`` (``/proc/<pid>/task/<tid>/comm``)."""
    out = {}
    for task in Path(f'/proc/{pid}/task').iterdir():
        try:
            out[int(task.name)] = (task / 'comm').read_text().strip()
        except OSError:  # the thread ended meanwhile
            continue
    return out


def by_name_s(
    before: dict[int, float], after: dict[int, float], names: dict[int, str]
) -> dict[str, float]:
    """CPU seconds between two :func:`thread_cpu_s` summed per thread name (a DDS
    receive thread per port, the executor's, the intake), largest first."""
    out: dict[str, float] = {}
    for k, v in after.items():
        name = names.get(k, '?')
        out[name] = out.get(name, 0.0) + v - before.get(k, 0.0)
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def busiest_s(before: dict[int, float], after: dict[int, float]) -> float:
    """CPU seconds of the thread that used the most between two :func:`thread_cpu_s`."""
    return max((v - before.get(k, 0.0) for k, v in after.items()), default=0.0)


def rss_mib(pid: int) -> float:
    """Resident set size of process ``pid``, MiB."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def load() -> str:
    """The 1-minute load average."""
    return Path('/proc/loadavg').read_text().split()[0]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rate-hz', type=float, default=120.0)
    parser.add_argument('--preset', default='paper4')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--no-calibrator', action='store_true', help='the matcher alone')
    parser.add_argument(
        '--visualizer', action='store_true',
        help='start the visualizer node too (as `mocap-calib live` does): its CPU and the '
        'frames its /diagnostics counted per camera',
    )  # fmt: skip
    parser.add_argument(
        '--sender-depth', type=int, default=100,
        help="history depth of the bench's camera writers (reliable; the detector node's is "
        "100, rclpy's default 10)",
    )  # fmt: skip
    parser.add_argument(
        '--src', type=Path, default=None,
        help='the nodes import mocap_calib from this tree (a baseline checkout, e.g. '
        '`git worktree add --detach /tmp/base main`); default: this checkout',
    )  # fmt: skip
    parser.add_argument(
        '--take-frames', type=int, default=12_000,
        help='frames simulated; a longer run replays them again',
    )  # fmt: skip
    parser.add_argument(
        '--segment-s', type=float, default=5.0,
        help="each node's CPU per message taken is also printed per segment of the sending "
        'window this long (does it grow with the run?)',
    )  # fmt: skip
    args = parser.parse_args()
    n_frames = int(args.seconds * args.rate_hz)
    n_take = max(1, min(n_frames, args.take_frames))
    session = simulate_session(
        SimConfig(preset=args.preset, wand_frames=n_take, validation_frames=1, static_frames=1),
        np.random.default_rng(args.seed),
    )
    rig, obs = session.rig, session.wand.observations
    period_ns = int(1e9 / args.rate_hz)
    order = np.argsort(obs.frame, kind='stable')
    starts = np.searchsorted(obs.frame[order], np.arange(n_take + 1))
    rows = [order[a:b] for a, b in zip(starts[:-1], starts[1:], strict=True)]

    def frame_msgs(i: int) -> list[object]:
        take_rows = rows[i % n_take]
        out = []
        for c in range(len(rig)):
            sel = take_rows[obs.cam_idx[take_rows] == c]
            fo = messages.FrameObservation(
                rig.names[c], i, 10**9 + i * period_ns, obs.uv_px[sel],
                np.full(sel.size, np.nan), rig.cameras[c].width_px, rig.cameras[c].height_px,
            )  # fmt: skip
            out.append(conv.markers_msg(fo))
        return out

    built = [frame_msgs(i) for i in range(n_frames)] if n_frames <= 100_000 else None

    tmp = Path(tempfile.mkdtemp(prefix='bench_matcher_node_'))
    env = dict(os.environ, PYTHONUNBUFFERED='1')
    if args.src is not None:
        env['PYTHONPATH'] = os.pathsep.join([str(args.src.resolve()), env.get('PYTHONPATH', '')])
    cams = '[' + ','.join(rig.names) + ']'
    # the parameters of the nodes' own tree (a baseline's nodes refuse a newer file's keys)
    params = (args.src or ROOT).resolve() / 'config/paper4.yaml'
    names = ['matcher'] + ([] if args.no_calibrator else ['calibrator'])
    names += ['visualizer'] if args.visualizer else []
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for name in names:
        extra = ['-p', f'rate_hz:={float(args.rate_hz)!r}'] if name == 'matcher' else []
        with (tmp / f'{name}.log').open('wb') as log:
            procs[name] = subprocess.Popen(
                [sys.executable, '-m', 'mocap_calib.ros.live', 'node', name, '--ros-args',
                 '--params-file', str(params), '-p', f'cameras:={cams}',
                 *extra], stdout=log, stderr=subprocess.STDOUT, env=env, cwd=tmp,
            )  # fmt: skip

    rclpy.init()
    peer = rclpy.create_node('bench_sender')
    rig_pub = peer.create_publisher(msgs.RigCalibration, '/mocap/rig', LATCHED)
    rig_pub.publish(conv.rig_msg(
        rig, stamp_ns=10**9, world_frame='world', calibration_id='bench', method='truth',
        gates_passed=True, message='',
    ))  # fmt: skip
    pubs = [
        peer.create_publisher(msgs.MarkerObservations, f'/mocap/{c}/markers', args.sender_depth)
        for c in rig.names
    ]
    matched = [0, 0]  # MatchedFrame received, of them wand-valid
    progress: dict[str, prog.NodeProgress] = {}
    diag: dict[str, str] = {}
    viz_frames: dict[str, int] = {}  # per camera, the frames the visualizer counted

    def on_matched(msg: msgs.MatchedFrame) -> None:
        matched[0] += 1
        matched[1] += int(msg.wand_valid)

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.hardware_id == 'matcher':
                diag.update({kv.key: kv.value for kv in st.values})
            elif st.name == f'mocap_calib: {st.hardware_id}':  # the visualizer's, per camera
                for kv in st.values:
                    if kv.key == 'frames':
                        viz_frames[st.hardware_id] = int(kv.value)

    peer.create_subscription(msgs.MatchedFrame, '/mocap/matched', on_matched, 1000)
    peer.create_subscription(
        msgs.StreamProgress, prog.PROGRESS_TOPIC,
        lambda m: progress.__setitem__(m.node, prog.progress_from_msg(m)), prog.progress_qos(),
    )  # fmt: skip
    peer.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    client = peer.create_client(StartCalibration, '/calibrator/calibrate')
    ex = SingleThreadedExecutor()
    ex.add_node(peer)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    def sample() -> tuple[float, dict[str, tuple[float, dict[int, float], int]]]:
        # (monotonic time, per node: process CPU s, its threads' CPU s, messages taken)
        out = {}
        for n, p in procs.items():
            pr = progress.get(n)
            took = sum(pr.received.values()) if pr else sum(viz_frames.values())
            out[n] = (cpu_s(p.pid), thread_cpu_s(p.pid), took)
        return time.monotonic(), out

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 120.0
        need = len(names)  # every camera topic has each node on it

        def wait(what: str, cond: object) -> None:
            while not cond():  # type: ignore[operator]
                if time.monotonic() > deadline or any(
                    p.poll() is not None for p in procs.values()
                ):
                    raise SystemExit(f'bench: {what} not ready; logs in {tmp}')
                time.sleep(0.05)

        wait('subscribers', lambda: all(p.get_subscription_count() >= need for p in pubs))
        wait('matcher rig', lambda: 'matcher' in progress and progress['matcher'].rig_stamp_ns)
        if not args.no_calibrator:
            wait('calibrator service', lambda: client.service_is_ready())
            req = StartCalibration.Request(
                mode='wand-only', target_wand_frames=min(n_frames + 1000, 1_000_000)
            )
            fut = client.call_async(req)
            wait('calibration start', fut.done)
            if not fut.result().success:
                raise SystemExit(f'bench: calibrator refused the start: {fut.result().message}')
        time.sleep(1.0)  # the discovery settles
        base = {n: progress.get(n) for n in names}
        viz0 = dict(viz_frames)
        load0 = load()
        cpu0 = {n: cpu_s(p.pid) for n, p in procs.items()}
        threads0 = {n: thread_cpu_s(p.pid) for n, p in procs.items()}
        rss0 = {n: rss_mib(p.pid) for n, p in procs.items()}
        c0, t0, late = time.thread_time(), time.monotonic(), 0.0
        segments = [sample()]  # (monotonic, per node: (process CPU, busiest thread, taken))
        seg_frames = max(1, int(args.segment_s * args.rate_hz))
        for i in range(n_frames):
            if i and i % seg_frames == 0:
                segments.append(sample())
            delay = t0 + i / args.rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                late = max(late, -delay)
            for p, m in zip(pubs, built[i] if built is not None else frame_msgs(i), strict=True):
                p.publish(m)
        elapsed, sender_cpu = time.monotonic() - t0, time.thread_time() - c0
        segments.append(sample())
        end = time.monotonic() + 10.0
        while matched[0] < n_frames and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.5)  # the last progress and status
        cpu = {n: cpu_s(p.pid) - cpu0[n] for n, p in procs.items()}
        threads1 = {n: thread_cpu_s(p.pid) for n, p in procs.items()}
        busiest = {n: busiest_s(threads0[n], threads1[n]) for n, p in procs.items()}
        named = {n: by_name_s(threads0[n], threads1[n], thread_names(p.pid))
                 for n, p in procs.items()}  # fmt: skip
        window = time.monotonic() - t0  # sending and drain
        rss = {n: rss_mib(p.pid) for n, p in procs.items()}
        load1 = load()
    finally:
        stop.set()
        spinner.join()
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        peer.destroy_node()
        rclpy.try_shutdown()

    rate = args.rate_hz
    src = args.src or ROOT
    print(f'nodes: mocap_calib of {src}')
    print(f'{len(rig)} cameras x {rate:g} Hz, {n_frames} frames; load average {load0} at the '
          f'start, {load1} at the end (2 cores)')  # fmt: skip
    print(f'  sender: {n_frames} frames in {elapsed:.2f} s ({n_frames / elapsed:.1f} Hz), worst '
          f'{1e3 * late:.1f} ms late, thread CPU {1e3 * sender_cpu / n_frames:.3f} ms per rig '
          'frame')  # fmt: skip
    lost = diag.get('lost', '0')
    print(f'  matcher: MatchedFrame published {matched[0]} of {n_frames} '
          f'({100.0 * matched[0] / n_frames:.2f} %), wand valid {matched[1]}; centroid '
          f"messages never taken (gaps in the cameras' frame_index) {lost}; at its last "
          f'status (1 Hz): sync complete {diag.get("sync_complete")}, incomplete '
          f'{diag.get("sync_incomplete")}, late {diag.get("sync_late")}')  # fmt: skip

    def took_topic(node: str, topic: str) -> int:  # its callbacks took (/mocap/progress)
        p1, p0 = progress.get(node), base.get(node)
        if p1 is None:
            return 0
        return p1.received.get(topic, 0) - (p0.received.get(topic, 0) if p0 else 0)

    # Where a message was lost: the nodes take from their DDS readers directly (no queue
    # of their own), so sent - taken is lost in the middleware or the reader's history.
    print(f'  per camera topic, sent / taken by {" / ".join(names)} (the rest never reached '
          "the node's callbacks: lost in the middleware or its reader's history): "
          + ', '.join(f'{c} {n_frames}/' + '/'.join(
              str(took_topic(n, f'/mocap/{c}/markers')) for n in names) for c in rig.names
          ))  # fmt: skip
    if 'calibrator' in procs:
        marks = sum(took_topic('calibrator', f'/mocap/{c}/markers') for c in rig.names)
        took = took_topic('calibrator', '/mocap/matched')
        print(f'  calibrator: took {took} MatchedFrame of {matched[0]} and {marks}'
              f' of {len(rig) * n_frames} MarkerObservations')  # fmt: skip
    if 'visualizer' in procs:
        print('  visualizer: frames its /diagnostics counted (1 Hz, the last), per camera, of '
              f'{n_frames} sent: ' + ', '.join(
                  f'{c} {viz_frames.get(c, 0) - viz0.get(c, 0)}' for c in rig.names))  # fmt: skip
    budget = 2e3 / rate
    total = sum(cpu.values()) + sender_cpu

    def taken(node: str) -> int:  # messages its callbacks took in the window (/mocap/progress)
        p1, p0 = progress.get(node), base.get(node)
        if node == 'visualizer':  # no progress: the markers its diagnostics counted
            return sum(viz_frames.values()) - sum(viz0.values())
        if p1 is None:
            return 0
        return sum(v - (p0.received.get(k, 0) if p0 else 0) for k, v in p1.received.items())

    for n in procs:
        per = 1e3 * cpu[n] / n_frames
        print(f'  CPU {n}: {per:.2f} ms per rig frame sent (process, all threads; '
              f'{1e3 * cpu[n] / max(matched[0], 1):.2f} per MatchedFrame published, '
              f'{1e3 * cpu[n] / max(taken(n), 1):.3f} per message taken of {taken(n)}) = '
              f'{per * rate / 1e3:.2f} cores at {rate:g} Hz; RSS {rss0[n]:.0f} -> '
              f'{rss[n]:.0f} MiB')  # fmt: skip
        busy = 1e3 * busiest[n] / max(taken(n), 1)
        print(f'    its busiest thread (the stream intake): {busy:.3f} ms per message taken, '
              f'{busiest[n] / window:.2f} of a core over the window ({window:.1f} s)')  # fmt: skip
        print('    per thread name, ms per message taken: ' + ', '.join(
            f'{name} {1e3 * s / max(taken(n), 1):.3f}' for name, s in named[n].items() if s > 0
        ))  # fmt: skip
    print(f'  per segment of ~{args.segment_s:g} s of sending (the progress counts lag up to '
          f'{prog.PROGRESS_PERIOD_S * 1e3:.0f} ms), CPU per message taken, process (busiest '
          'thread):')  # fmt: skip
    for (ta, a), (tb, b) in zip(segments[:-1], segments[1:], strict=True):
        parts = []
        for n in procs:
            msgs_n = max(b[n][2] - a[n][2], 1)
            busy = busiest_s(a[n][1], b[n][1])
            parts.append(f'{n} {1e3 * (b[n][0] - a[n][0]) / msgs_n:.3f} ({1e3 * busy / msgs_n:.3f}'
                         f') of {b[n][2] - a[n][2]}')  # fmt: skip
        print(f'    {ta - t0:5.1f}-{tb - t0:5.1f} s: ' + ', '.join(parts))
    print(f'  CPU budget: 2 cores / {rate:g} Hz = {budget:.2f} ms per rig frame; nodes + '
          f'sender used {1e3 * total / n_frames:.2f} ms')  # fmt: skip
    if matched[0] == n_frames:
        shutil.rmtree(tmp, ignore_errors=True)
        return 0
    print(f'  node logs and the calibrator output kept in {tmp}')
    return 1


if __name__ == '__main__':
    raise SystemExit(main())
