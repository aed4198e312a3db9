"""The camera host of ``test_several_hosts``: the live replay, paused once mid wand take.

``python test/ros/camera_host.py PAUSE_S READY GO -- REPLAY ARGS...`` runs
``mocap_calib.ros.live replay REPLAY ARGS...`` (the replay ``mocap-calib live`` starts),
with one more hold ``PAUSE_S`` seconds of recording into the bag's wand take: there it
writes the log time it holds at to ``READY`` (atomically) and waits until the file ``GO``
exists, then goes on. The test cuts the network link while the replay holds, so the link
is down mid-take whatever the load: the take has frames left on both sides of the cut.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from mocap_calib.io.bags.reader import BagReader
from mocap_calib.io.bags.session import take_records
from mocap_calib.ros.live import replay_main

#: Longest wait for GO before the replay gives up (stops), s.
GO_WAIT_S = 900.0


def main(argv: list[str]) -> int:
    pause_s, ready, go, sep, *replay = argv
    if sep != '--' or not replay:
        print('usage: camera_host.py PAUSE_S READY GO -- BAG [replay options]', file=sys.stderr)
        return 2
    with BagReader(Path(replay[0])) as bag:
        wand = [t for t, r in take_records(bag) if r.name == 'wand']
    if not wand:
        print(f'{replay[0]}: no wand take record', file=sys.stderr)
        return 2
    at_ns = wand[0] + round(float(pause_s) * 1e9)

    def pause(t_ns: int) -> bool:
        tmp = Path(ready).with_suffix('.tmp')
        tmp.write_text(f'{t_ns}\n')
        os.replace(tmp, ready)
        print(f'camera host: holding at log time {t_ns} until {go} exists', flush=True)
        deadline = time.monotonic() + GO_WAIT_S
        while not Path(go).exists():
            if time.monotonic() > deadline:
                print(f'camera host: no {go} after {GO_WAIT_S:g} s; stopping', flush=True)
                return False
            time.sleep(0.05)
        print('camera host: going on', flush=True)
        return True

    return replay_main(replay, pauses={at_ns: pause})


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
