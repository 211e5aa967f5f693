"""Control-loop timing of the sim daemon (issue: daemon core).

    uv run python bench/loop_timing.py              # 60 s per condition
    uv run python bench/loop_timing.py --seconds 5  # a quick look
    uv run python bench/loop_timing.py --kernel-trace --set loop.isolate_cpu=1  # see below

Each condition runs ``coachd.daemon.main.run_daemon`` in a fresh process
(the real daemon path: MuJoCo driver, executor, Ruckig, gate, paced loop),
executing roll-outs back to back. Conditions: the 2-DoF via-point arm at
500 Hz and the iiwa 14 with a Cartesian primitive (per-cycle IK) at 500 Hz
and 1 kHz; idle machine, or one CPU-bound process per core beside it;
SCHED_FIFO (priority 80, mlockall) or normal scheduling; and each of them with
the compiled cycle (``loop.kernel: compiled``, one C++ call for interpolation,
Ruckig, gate and clamp) and the pure-Python reference (``reference``), one
right after the other. "Own work" is each cycle's work minus its driver
write (for MuJoCo the physics step, which a real robot does not cost the
loop), per cycle. Writes ``bench/results/loop/results.json`` and ``table.md``.

``--kernel-trace`` (root) records the kernel's scheduling trace around each
condition and names, per missed deadline, what held the loop's CPU
(``coachd.daemon.kernel_trace``); ``--set KEY=VALUE`` passes a profile override
to every daemon (``loop.isolate_cpu=1``: the loop on a CPU of its own).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from coachd.daemon.kernel_trace import KernelTrace, attribute_file, verdict_class
from coachd.launch.processes import standalone_daemon

OUT = Path(__file__).resolve().parent / "results" / "loop"

CONDITIONS = [
    # (profile, rate, load, fifo)
    ("sim", 500, False, True),
    ("sim", 500, True, True),
    ("sim-iiwa", 500, False, True),
    ("sim-iiwa", 500, True, True),
    ("sim-iiwa", 1000, False, True),
    ("sim-iiwa", 1000, True, True),
    ("sim-iiwa", 1000, False, False),
    ("sim-iiwa", 1000, True, False),
]

HOG = "import time\nend = time.time() + {s}\nwhile time.time() < end:\n    pass\n"


KERNELS = ("compiled", "reference")


def steal_ms() -> float:
    """CPU time the hypervisor gave to other guests so far (all CPUs, /proc/stat), in ms."""
    with open("/proc/stat") as f:
        fields = f.readline().split()
    return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")


EXCERPTS = 30  # misses per condition whose trace lines the results keep


def attribute_misses(result: dict, trace: Path, note: str = "") -> None:
    """Each missed deadline of ``result`` told by the kernel trace kept in ``trace``: what
    ran on the loop's CPU from the pacing sleep's due end to the cycle's start (in place:
    ``timing.misses[i].kernel_trace`` with a trace excerpt, ``timing.miss_trace`` counts by
    class, ``timing.miss_trace_detail`` by verdict)."""
    timing = result["timing"]
    misses = timing.get("misses", [])
    loop_tid = int(result["loop_tid"])
    ours = {int(k): v for k, v in result.get("threads", {}).items() if int(k) != loop_tid}
    spin_ns = round(float(result.get("spin_s", 200e-6)) * 1e9)
    windows = []
    for m in misses:
        start = int(m["start_ns"])
        deadline = start - round(float(m["lateness_us"]) * 1e3)
        windows.append((deadline - spin_ns, start))  # from the pacing sleep's due end
    # woken half a period late or more: inside the sleep call throughout the window
    half_us = 0.5e6 / float(result["rate_hz"])
    asleep = [float(m["woken_late_us"]) >= half_us for m in misses]
    found, span = attribute_file(trace, windows, loop_tid, ours, asleep=asleep)
    classes: dict[str, int] = {}
    detail: dict[str, int] = {}
    for k, (m, got) in enumerate(zip(misses, found, strict=True)):
        if k >= EXCERPTS:  # the trace's lines for the first misses only (the JSON's size)
            got.pop("lines", None)
        m["kernel_trace"] = got
        verdict = str(got["verdict"])
        classes[verdict_class(verdict)] = classes.get(verdict_class(verdict), 0) + 1
        detail[verdict] = detail.get(verdict, 0) + 1
    timing["miss_trace"] = classes
    timing["miss_trace_detail"] = detail
    result["kernel_trace"] = {
        "note": note,
        "span_s": None if span is None else [span[0] / 1e9, span[1] / 1e9],
        "kept": str(trace),
    }


def trace_path(out: Path, profile: str, rate: int, load: bool, fifo: bool, kernel: str) -> Path:
    sched = "fifo" if fifo else "other"
    return out / "traces" / f"{profile}_{rate}_{'hogs' if load else 'idle'}_{sched}_{kernel}.txt.gz"


def run_condition(
    profile: str,
    rate: int,
    load: bool,
    fifo: bool,
    seconds: float,
    kernel: str = "compiled",
    trace: bool = False,
    extra: tuple[str, ...] = (),
    keep_trace: Path | None = None,
) -> dict:
    load_before = os.getloadavg()  # other work on the machine (a shared one: say so)
    steal_before = steal_ms()
    hogs = []
    if load:
        hogs = [
            subprocess.Popen([sys.executable, "-c", HOG.format(s=seconds + 10)])
            for _ in range(os.cpu_count() or 1)
        ]
        time.sleep(0.5)
    cmd = standalone_daemon(
        "--profile",
        profile,
        "--rate",
        str(rate),
        "--duration",
        str(seconds),
        "--set",
        f"loop.kernel={kernel}",
        *extra,
    )
    if fifo:
        cmd += ["--realtime-priority", "80", "--lock-memory"]
    else:  # a daemon started by hand runs SCHED_FIFO 50 unless told 0
        cmd += ["--realtime-priority", "0"]
    tracer = KernelTrace(f"coachd_loop_{os.getpid()}") if trace else None
    note = tracer.start() if tracer is not None else ""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 60)
        if tracer is not None and keep_trace is not None:
            tracer.stop(keep_trace)
    finally:
        if tracer is not None:
            tracer.close()
        for h in hogs:
            h.kill()
            h.wait()
    text = proc.stdout
    result = json.loads(text[text.index("{") :])
    if tracer is not None and keep_trace is not None:  # (kept, not committed: tens of MB)
        attribute_misses(result, keep_trace, note)
    result["extra_args"] = list(extra)
    result.update(load=load, fifo_requested=fifo, loadavg_before=load_before, kernel=kernel)
    result["loadavg_after"] = os.getloadavg()
    result["steal_ms"] = steal_ms() - steal_before  # the hypervisor's, during the run
    return result


def in_process(cycles: int = 5000) -> dict:
    """The numeric call alone and a policy swap, per kernel, in this process (sim-iiwa).

    The call: interpolate the plan, Ruckig, gate, clamp — fed its own output as the
    measurement (no simulation, so no cache traffic from MuJoCo: a lower bound of what
    the call costs in the loop). The swap: the executor takes another plan (the kernel is
    handed its arrays).
    """
    import numpy as np

    from coachd.config.loader import resolve
    from coachd.daemon.numeric import Mode
    from coachd.daemon.setup import build_core, sim_setup, with_loop

    setup = sim_setup(resolve("sim-iiwa"), pace=False)
    out: dict[str, dict] = {"loadavg_before": list(os.getloadavg())}
    for kernel in KERNELS:
        core = build_core(with_loop(setup, kernel=kernel))
        core.start()
        core.arm()
        core.run(3)
        numeric, ex = core.numeric, core.executor
        q0 = ex.plan.q[0]
        core.filter.reset(q0)
        numeric.measured[:] = q0
        core.gate.reset(q0, 0.0)
        duration = ex.plan.duration
        call = np.zeros(cycles, np.int64)
        clock = time.perf_counter_ns
        for i in range(cycles):
            t = i * 1e-3
            core.gate.target_refreshed(t)
            t0 = clock()
            numeric.step(Mode.EXECUTE, t, t % duration, False, False)
            call[i] = clock() - t0
            numeric.measured[:] = core.filter.position
        plans = [ex.plan, ex.planner.first_plan(ex.primitive.weights)]
        swap = np.zeros(cycles, np.int64)
        for i in range(cycles):
            t0 = clock()
            ex._take(plans[i % 2])
            swap[i] = clock() - t0
        core.close()
        out[kernel] = {
            "call_p50_us": float(np.percentile(call, 50) / 1e3),
            "call_p99_us": float(np.percentile(call, 99) / 1e3),
            "swap_p50_us": float(np.percentile(swap, 50) / 1e3),
            "swap_p99_us": float(np.percentile(swap, 99) / 1e3),
        }
    out["loadavg_after"] = list(os.getloadavg())
    return out


def table(rows: list[dict]) -> str:
    head = (
        "| profile | rate | load | sched | kernel | cycles "
        "| lateness p50 / p99 / p99.9 / max (µs) | late | missed | work p50 / p99 (µs) "
        "| own work (w/o driver write) p50 / p99 (µs) "
        "| executor · Ruckig · gate · write, p50 / p99 (µs) | missed because "
        "| woken late p99 / max · GIL wait p99 / max (µs) | steal (ms) | load avg | end |"
    )
    lines = [head, "|" + " --- |" * 17]
    for r in rows:
        t = r["timing"]
        s50, s99 = t["stage_p50_us"], t["stage_p99_us"]
        stages = " · ".join(
            f"{s50[k]:.0f}/{s99[k]:.0f}" for k in ("executor", "filter", "gate", "write")
        )
        sched = (
            "FIFO" if any(n.startswith("SCHED_FIFO priority") for n in r["realtime"]) else "normal"
        )
        if sched == "FIFO" and not r.get("fifo_requested", True):
            sched = "FIFO (normal requested)"  # results of a run before the fix of this label
        own = f"{t.get('work_excl_write_p50_us', float('nan')):.0f} / " + (
            f"{t.get('work_excl_write_p99_us', float('nan')):.0f}"
        )
        end = "ran to time" if r["fault"] is None else f"FAULT: {r['fault']}"
        causes = ", ".join(f"{k} {v}" for k, v in t.get("miss_causes", {}).items() if v) or "–"
        traced = t.get("miss_trace")
        if traced is not None:
            causes += "; kernel trace: " + (
                ", ".join(f"{k} {v}" for k, v in sorted(t["miss_trace_detail"].items())) or "–"
            )
        chance = t.get("steal_chance", float("nan"))
        if chance == chance:  # not NaN: some misses were the hypervisor's
            causes += f" (chance {100 * chance:.1f} %)"
        expected = t.get("steal_expected_shown", float("nan"))
        if expected == expected and t["missed_deadlines"]:
            causes += f"; {expected:.1f} hypervisor expected if all late wake-ups were"
        wake = (
            f"{t.get('wake_late_p99_us', float('nan')):.0f} / "
            f"{t.get('wake_late_max_us', float('nan')):.0f} · "
            f"{t.get('gil_wait_p99_us', float('nan')):.0f} / "
            f"{t.get('gil_wait_max_us', float('nan')):.0f}"
        )
        lines.append(
            f"| {r['profile']} | {r['rate_hz']:.0f} Hz | {'2 hogs' if r['load'] else 'idle'} "
            f"| {sched} | {r.get('kernel', 'reference')} | {t['cycles']} "
            f"| {t['lateness_p50_us']:.1f} / {t['lateness_p99_us']:.1f}"
            f" / {t['lateness_p999_us']:.1f} / {t['lateness_max_us']:.0f} | {t['late_cycles']} "
            f"| {t['missed_deadlines']} | {t['work_p50_us']:.0f} / {t['work_p99_us']:.0f} "
            f"| {own} | {stages} | {causes} | {wake} | {r.get('steal_ms', float('nan')):.0f} "
            f"| {r.get('loadavg_before', [float('nan')])[0]:.1f} | {end} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--kernels", nargs="+", choices=KERNELS, default=list(KERNELS), help="cycles to compare"
    )
    ap.add_argument("--profiles", nargs="+", default=None, help="only these profiles' conditions")
    ap.add_argument(
        "--render",
        action="store_true",
        help="re-render table.md from the results.json there (with --kernel-trace: attribute "
        "its misses again from the traces it kept)",
    )
    ap.add_argument(
        "--in-process",
        action="store_true",
        help="only the in-process part: the numeric call alone and a policy swap, per kernel",
    )
    ap.add_argument(
        "--kernel-trace",
        action="store_true",
        help="record the kernel's scheduling trace (tracefs, root) and name what ran on the "
        "loop's CPU in each missed deadline",
    )
    ap.add_argument("--rates", nargs="+", type=int, default=None, help="only these loop rates (Hz)")
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a profile override for every condition's daemon (e.g. loop.isolate_cpu=1)",
    )
    ap.add_argument("--skip-in-process", action="store_true", help="only the daemon conditions")
    args = ap.parse_args(argv)
    from tqdm import tqdm

    ap_skip = args.skip_in_process
    if args.in_process or not (args.render or ap_skip):
        micro = in_process()
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "in_process.json").write_text(json.dumps(micro, indent=1))
        print(json.dumps(micro, indent=1))
        if args.in_process:
            return 0
    if args.render:
        doc = json.loads((args.out / "results.json").read_text())
        rows, args.seconds = doc["conditions"], doc["seconds_per_condition"]
        if args.kernel_trace:  # attribute the misses again from the traces kept there
            for r in rows:
                if r.get("kernel_trace"):
                    attribute_misses(r, Path(r["kernel_trace"]["kept"]), r["kernel_trace"]["note"])
            (args.out / "results.json").write_text(json.dumps(doc, indent=1))
    else:
        rows = []
        runs = [
            (c, k)
            for c in CONDITIONS
            if (args.profiles is None or c[0] in args.profiles)
            and (args.rates is None or c[1] in args.rates)
            for k in args.kernels
        ]
        for (profile, rate, load, fifo), kernel in tqdm(runs, desc="loop timing", unit="run"):
            extra = tuple(a for o in args.overrides for a in ("--set", o))
            rows.append(
                run_condition(
                    profile,
                    rate,
                    load,
                    fifo,
                    args.seconds,
                    kernel,
                    args.kernel_trace,
                    extra,
                    keep_trace=trace_path(args.out, profile, rate, load, fifo, kernel)
                    if args.kernel_trace
                    else None,
                )
            )
        doc = {
            "benchmark": "loop_timing",
            "seconds_per_condition": args.seconds,
            "machine": {"cpus": os.cpu_count()},
            "conditions": rows,
        }
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.json").write_text(json.dumps(doc, indent=1))
    header = (
        f"Loop timing: {args.seconds:.0f} s per condition, roll-outs back to back; 'late' = "
        "more than 100 µs late, 'missed' = a whole period late. Stage costs are of each stage "
        "alone ('write' includes the MuJoCo step; with the compiled kernel 'executor' is the "
        "plan interpolation and Ruckig and gate are inside the one call); 'own work' is each "
        "cycle's work minus its driver write. 'Missed because' classifies each missed deadline "
        "(coachd.daemon.timing.CycleStats.miss_report): hypervisor = the steal time the "
        "hypervisor took from the loop's CPU in the miss's window (a period before its "
        "deadline to 20 ms after the cycle began; /proc/stat per CPU, sampled every 4 ms, "
        "in 10 ms ticks) was at least its lateness — in brackets, the chance of as much "
        "steal on one CPU in any window as long, and how many hypervisor misses to expect if "
        "every late wake-up were a pause as long as its lateness (a pause of p ms moves the "
        "10 ms counter with chance p/10); every miss, with its evidence, is in "
        "results.json: timing.misses; woken_late = the pacing sleep ended half a "
        "period or more late, with no such steal seen (the kernel did not run the thread: "
        "another real-time thread, or a pause the 10 ms ticks did not show), gil_wait = "
        "woken in time but waited for the GIL, stall = every stage of the cycle before "
        "slow at once (the CPU taken away "
        "mid-cycle), overrun = the cycle before ran long in one part (ours), slack_work = "
        "planning in the slack ran past the deadline. 'kernel trace' (with --kernel-trace): "
        "what held the loop's CPU from the pacing sleep's due end to the cycle's start, per "
        "miss (coachd.daemon.kernel_trace.attribute: hypervisor = silence no guest code "
        "explains for half the lateness or more; loop = our own work; else the kernel "
        "thread, interrupt, softirq, thread of ours or other process that held it). Steal: "
        "CPU time the hypervisor gave to other guests during the run (/proc/stat, both "
        "CPUs). Load avg: the 1-minute load average before the run (a shared machine).\n\n"
    )
    (args.out / "table.md").write_text(header + table(rows) + "\n")
    print(header + table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
