"""FRI reply latency and lost replies: the daemon against the robot emulator over UDP.

    uv run python bench/fri_latency.py              # 60 s of commanding at 2 ms and 5 ms
    uv run python bench/fri_latency.py --seconds 5

Starts ``coachd emulate fri`` (the robot side, the clock) and ``coachd daemon
--profile iiwa-fri`` (exactly as on the robot: it listens on 30200) as two
processes; the daemon arms when the robot reaches COMMANDING_ACTIVE and runs
roll-outs back to back. The emulator runs SCHED_FIFO 80 (a robot controller
is real-time), the daemon SCHED_FIFO 70. Latency is what the robot sees:
monitoring message sent → command received. Writes ``bench/results/fri/{results.json,table.md}``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from coachd.launch.processes import standalone_daemon

OUT = Path(__file__).resolve().parent / "results" / "fri"


def run(period_ms: int, seconds: float) -> dict:
    daemon = subprocess.Popen(
        standalone_daemon(
            "--profile",
            "iiwa-fri",
            "--rate",
            str(1000 // period_ms),
            "--realtime-priority",
            "70",
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(1.5)  # the daemon binds its port and waits for the robot
    emu = subprocess.run(
        [
            sys.executable,
            "-m",
            "coachd.cli",
            "emulate",
            "fri",
            "--send-period",
            str(period_ms),
            "--active",
            str(seconds),
            "--realtime-priority",
            "80",
        ],
        capture_output=True,
        text=True,
        timeout=seconds + 60,
    )
    out, _ = daemon.communicate(timeout=60)
    robot = json.loads(emu.stdout)
    d = json.loads(out[out.index("{") :])
    return {
        "send_period_ms": period_ms,
        "commanding_s": seconds,
        "robot": robot,
        "daemon": {k: d[k] for k in ("rollouts", "completed", "phase", "fault", "timing")},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    rows = [run(p, args.seconds) for p in (5, 2)]
    lines = [
        "| send period | commanding | replies / expected | lost replies while commanding "
        "| latency p50 / p99 / max (µs) | roll-outs | daemon ended by |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        rb, lat = r["robot"], r["robot"]["latency_us"]
        lines.append(
            f"| {r['send_period_ms']} ms | {r['commanding_s']:.0f} s | {rb['replies']} / "
            f"{rb['expected_replies']} | {rb['missed_while_commanding']} | {lat['p50']:.0f} / "
            f"{lat['p99']:.0f} / {lat['max']:.0f} | {r['daemon']['completed']} | "
            f"{r['daemon']['fault']} |"
        )
    md = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1))
    (args.out / "table.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
