"""Sample each CPU's steal time until SIGTERM: ``python bench/steal_sampler.py OUT [PERIOD]``.

Steal time (``/proc/stat``, the 8th value of each ``cpuN`` line) is the time the
hypervisor ran something else while this VM's virtual CPU was ready to run. The
sampler writes ``{"tick_s", "samples": [[CLOCK_MONOTONIC s, steal ticks of cpu0, cpu1,
…], …]}`` to OUT when it is ended. Standard library only, so it starts at once
(bench/fri_latency.py runs it beside the robot and the daemon, niced).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time


def main(out: str, period: float = 0.05) -> None:
    tick = 1.0 / os.sysconf("SC_CLK_TCK")
    samples: list[list[float]] = []
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    while not stop:
        with open("/proc/stat") as f:
            cpus = [line.split() for line in f if line.startswith("cpu") and line[3] != " "]
        samples.append([time.monotonic(), *(int(c[8]) for c in cpus)])
        time.sleep(period)
    with open(out, "w") as f:
        json.dump({"tick_s": tick, "samples": samples}, f)


if __name__ == "__main__":
    main(sys.argv[1], *(float(a) for a in sys.argv[2:3]))
