"""Advice-to-motion latency over the bus, the daemon's bus I/O cost, and an advice flood.

    uv run python bench/advice_latency.py            # 1000 advices, then a 30 s 1 kHz flood
    uv run python bench/advice_latency.py --quick    # 100 advices, 5 s flood

Each is run once per cycle kernel (``--kernels``: the compiled cycle and the
pure-Python reference, ``loop.kernel``), one after the other, and tabled side
by side. Real processes over Zenoh on loopback: ``coachd daemon --mode auto``
(``--profile``, sim-iiwa by default: the 7-DoF arm with a Cartesian primitive,
1 kHz by default — ``--rate``; the primitive keeps its own 10 ms sampling —
SCHED_FIFO 60 when permitted — how a lab PC runs it) and
``coachd learner --method coach`` (every roll-out corrected). This process
is the advice client.

1. **Latency**: while a roll-out executes (roll-out time 0.15–0.40 s, so the
   credit window holds samples), put one advice, stamped with this clock;
   the learner credits it, publishes the corrected weights, the daemon
   plans and previews them in its cycles' slack, swaps them in at the next
   cycle boundary and answers with an ack when planning finished: latency =
   ack stamp − advice stamp (one machine, one clock). Signs alternate, so
   the policy stays put. The daemon's own timing splits the cycles in which
   a plan was swapped in, those after planning ran, and all others.
2. **Flood**: a separate process puts advice at 1 kHz (no rate limit) for
   ``--flood-seconds`` while roll-outs run; the daemon's missed deadlines
   and lateness come from its own timing record.

The daemon's bus I/O per loop iteration (poll + publish, previews
included) is its ``bus_io`` record. Writes
``bench/results/latency/{results.json,table.md,latency.png}``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from coachd.bus.messages import Advice, AdviceResult, Policy, PolicyAck, State
from coachd.bus.session import open_bus
from coachd.config.loader import resolve
from coachd.launch.processes import coachd_command, free_port
from coachd.learner.setup import learning_setup
from coachd.wiring import bus_config

OUT = Path(__file__).resolve().parent / "results" / "latency"
PROFILE = ["sim-iiwa"]  # set from --profile
KERNEL = ["compiled"]  # the daemon's loop.kernel (set per run)

FLOOD = r"""
import sys, time, numpy as np
from coachd.bus.messages import Advice
from coachd.bus.session import open_bus
from coachd.config.loader import resolve
from coachd.wiring import bus_config
from coachd.learner.setup import learning_setup
endpoint, seconds, profile = sys.argv[1], float(sys.argv[2]), sys.argv[3]
dims = learning_setup(profile).dims
with open_bus(bus_config(resolve(profile).profile, endpoint), "client", dims) as bus:
    time.sleep(0.5)
    h, n, t = np.zeros(dims.n_task, dtype=np.int8), 0, time.monotonic()
    h[0] = 1
    end = t + seconds
    while time.monotonic() < end:
        h = -h
        bus.send(Advice(h=h, pressed_at=time.time(), source="other"))
        n += 1
        t += 1e-3
        time.sleep(max(t - time.monotonic(), 0.0))
    print(n / seconds)
"""


def _start(name: str, argv: list[str], logs: Path) -> subprocess.Popen[bytes]:
    logs.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(
        argv,
        stdout=(logs / f"{name}.out").open("wb"),
        stderr=(logs / f"{name}.log").open("wb"),
        stdin=subprocess.DEVNULL,
    )


RATE = [1000]  # the daemon's loop rate, Hz (set from --rate)


def _system(
    endpoint: str, logs: Path, priority: int | None, learner_priority: int | None
) -> list[subprocess.Popen[bytes]]:
    rt = ["--realtime-priority", str(priority)] if priority else []
    kernel, _, planner = KERNEL[0].partition("-")  # "compiled-slack": the planner in the slack
    rt += ["--rate", str(RATE[0]), "--profile", PROFILE[0], "--set", f"loop.kernel={kernel}"]
    rt += ["--set", f"loop.planner={planner or 'thread'}"]
    lrt = ["--realtime-priority", str(learner_priority)] if learner_priority else []
    ck = ["--checkpoint", str(logs / "checkpoint.npz")]
    for old in (logs / "checkpoint.npz", logs / "checkpoint.npz.journal"):
        old.unlink(missing_ok=True)
    daemon = _start(
        "daemon", coachd_command("daemon", "--mode", "auto", "--bus", endpoint, *rt), logs
    )
    time.sleep(1.5)
    # This client presses at set times, unrelated to any miss of the robot: it measures the
    # system's latency, not a person. The online estimate of the person's reaction window
    # (learner.coach.delay_window: online) would follow its noise (here it moved to
    # 300-600 ms, and every press earlier than 0.3 s into a roll-out was refused as
    # outside the window), so the window stays the profile's.
    fixed = ("--set", "learner.coach.delay_window=fixed")
    learner = _start(
        "learner",
        coachd_command(
            "learner",
            "--method",
            "coach",
            "--profile",
            PROFILE[0],
            "--bus",
            endpoint,
            *fixed,
            *ck,
            *lrt,
        ),
        logs,
    )
    return [daemon, learner]


def _stop(procs: list[subprocess.Popen[bytes]], logs: Path) -> dict:
    for p in reversed(procs):
        p.send_signal(signal.SIGINT)
        p.wait(30)
    return json.loads((logs / "daemon.out").read_text())


def measure_latency(
    n_advice: int, logs: Path, priority: int | None, learner_priority: int | None
) -> tuple[list[float], dict]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = _system(endpoint, logs, priority, learner_priority)
    latencies: list[float] = []
    learner_ms: list[float] = []  # advice put → corrected policy put by the learner
    daemon_ms: list[float] = []  # the learner's corrected policy put → the daemon's ack
    credited_ms: list[float] = []  # advice put → the learner's answer (COACH update done)
    answered_to_policy_ms: list[float] = []  # the learner's answer → its corrected policy put
    policy_put: dict[int, float] = {}
    lost = 0
    try:
        dims = learning_setup(PROFILE[0]).dims
        bus_cfg = bus_config(resolve(PROFILE[0]).profile, endpoint)  # its robot name, too
        with open_bus(bus_cfg, "client", dims) as bus:
            box = bus.mailbox(State, Policy, PolicyAck, AdviceResult)
            state: State | None = None
            corrections: set[int] = set()
            sign = 1
            while len(latencies) < n_advice:
                msg = box.get(0.5)
                while msg is not None:  # catch up: act on the freshest state
                    if isinstance(msg, State):
                        state = msg
                    elif isinstance(msg, Policy) and msg.correction:
                        corrections.add(msg.version)
                    msg = box.get(0.0)
                if state is None or state.phase != "executing":
                    continue
                if not 0.15 <= state.rollout_time <= 0.40:
                    continue
                sign = -sign
                t_put = time.time()
                bus.send(Advice(h=np.full(dims.n_task, sign, np.int8), pressed_at=t_put))
                got = None
                answered = None
                end = time.monotonic() + 0.1
                while got is None and time.monotonic() < end:
                    m = box.get(0.01)
                    if isinstance(m, AdviceResult) and m.pressed_at == t_put:
                        answered = m.stamp  # sent by the learner right after its COACH update
                        credited_ms.append((m.stamp - t_put) * 1e3)
                    elif isinstance(m, Policy) and m.correction:
                        corrections.add(m.version)
                        learner_ms.append((m.stamp - t_put) * 1e3)
                        policy_put[m.version] = m.stamp
                        if answered is not None:
                            answered_to_policy_ms.append((m.stamp - answered) * 1e3)
                    elif isinstance(m, PolicyAck) and m.accepted and m.version in corrections:
                        got = m
                        if m.version in policy_put:
                            daemon_ms.append((m.stamp - policy_put[m.version]) * 1e3)
                    elif isinstance(m, State):
                        state = m
                if got is None:
                    lost += 1  # e.g. the roll-out ended first
                else:
                    latencies.append((got.stamp - t_put) * 1e3)
                time.sleep(0.01)
                if len(latencies) % 100 == 0 and latencies:
                    print(f"  {len(latencies)} advices", file=sys.stderr)
    finally:
        daemon = _stop(procs, logs)
    daemon["unanswered_advice"] = lost
    daemon["advice_to_learner_policy_ms"] = _pct(learner_ms) if learner_ms else None
    daemon["policy_to_ack_ms"] = _pct(daemon_ms) if daemon_ms else None
    daemon["advice_to_learner_answer_ms"] = _pct(credited_ms) if credited_ms else None
    daemon["learner_answer_to_policy_ms"] = (
        _pct(answered_to_policy_ms) if answered_to_policy_ms else None
    )
    return latencies, daemon


def measure_flood(
    seconds: float, logs: Path, priority: int | None, learner_priority: int | None
) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = _system(endpoint, logs, priority, learner_priority)
    try:
        time.sleep(3.0)  # roll-outs under way
        flood = subprocess.run(
            [sys.executable, "-c", FLOOD, endpoint, str(seconds), PROFILE[0]],
            capture_output=True,
            text=True,
            timeout=seconds + 60,
            check=True,
        )
        rate = float(flood.stdout.strip())
    finally:
        daemon = _stop(procs, logs)
    daemon["flood_rate_hz"] = rate
    return daemon


def planning_stages(jobs: int = 30) -> dict:
    """Where a correction's planning time goes, per stage, in this process (sim-iiwa).

    Each planner plans the same corrections (a third of the horizon kept) to the end at
    once, so a stage's time is its compute time; the thread variant is handed each job as
    the loop does it and polled every 50 µs (its submit → ready is wall-clock).
    """
    from coachd.daemon.planner import STAGES
    from coachd.daemon.setup import build_core, sim_setup, with_loop

    setup = sim_setup(resolve(PROFILE[0]), pace=False)
    out: dict[str, dict] = {}
    rng = np.random.default_rng(5)
    for name in ("reference", "compiled-slack", "compiled"):
        core = build_core(with_loop(setup, kernel=name.partition("-")[0]))
        planner = core.executor.planner
        if name != "reference":
            planner.use_compiled(threaded=name == "compiled")
        w0 = core.executor.plan.weights.copy()
        keep = planner.primitive.n_samples // 3
        stages, total = [], []
        for _ in range(jobs):
            planner.submit(w0 + rng.normal(0.0, 0.01, w0.shape), 2, core.executor.plan, keep)
            t0 = time.perf_counter_ns()
            if name == "compiled":
                while planner.busy:  # as the loop: a poll per slack, never a wait
                    planner.work(time.perf_counter_ns() + 50_000)
                    time.sleep(50e-6)
            else:
                planner.work(None)
            total.append((time.perf_counter_ns() - t0) / 1e6)
            stages.append(planner.stage_ns / 1e6)
            assert planner.outcomes.pop().accepted
            planner.ready = None
        s = np.asarray(stages)
        out[name] = {
            "job_ms": _pct(total),
            "stage_p50_ms": dict(zip(STAGES, np.percentile(s, 50, axis=0).tolist(), strict=True)),
        }
    return out


def _scaled(d: dict | None, unit: float) -> dict | None:
    return None if not d else {k: (v * unit if k != "n" else v) for k, v in d.items()}


def _pct(x: list[float]) -> dict[str, float]:
    a = np.asarray(x)
    return {
        "n": int(a.size),
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--advice", type=int, default=1000)
    ap.add_argument("--flood-seconds", type=float, default=30.0)
    ap.add_argument("--quick", action="store_true", help="100 advices, 5 s flood")
    ap.add_argument("--priority", type=int, default=60, help="daemon SCHED_FIFO (0 = none)")
    ap.add_argument(
        "--learner-priority", type=int, default=40, help="learner main thread SCHED_FIFO (0 = none)"
    )
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--rate", type=int, default=1000, help="the daemon's loop rate, Hz")
    ap.add_argument("--profile", default="sim-iiwa", help="the daemon's and learner's profile")
    ap.add_argument(
        "--kernels",
        nargs="+",
        choices=("compiled", "compiled-slack", "reference"),
        default=["compiled", "compiled-slack", "reference"],
        help="the daemon's kernels to compare: loop.kernel, and for the compiled one where its "
        "planner runs (loop.planner: compiled = its thread, compiled-slack = the loop's slack)",
    )
    ap.add_argument("--render", action="store_true", help="re-render table.md from results.json")
    args = ap.parse_args()
    if args.render:
        print(render(json.loads((Path(args.out) / "results.json").read_text())))
        return
    RATE[0] = args.rate
    PROFILE[0] = args.profile
    load_before = os.getloadavg()
    if args.quick:
        args.advice, args.flood_seconds = 100, 5.0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prio, lprio = args.priority or None, args.learner_priority or None
    if os.geteuid() != 0:
        prio = lprio = None  # SCHED_FIFO needs root or LimitRTPRIO
    stages = planning_stages()
    runs = {}
    for kernel in args.kernels:
        KERNEL[0] = kernel
        lat, d1 = measure_latency(args.advice, out / f"logs-latency-{kernel}", prio, lprio)
        d2 = measure_flood(args.flood_seconds, out / f"logs-flood-{kernel}", prio, lprio)
        runs[kernel] = {
            "advice_to_motion_ms": _pct(lat),
            "unanswered_advice": d1["unanswered_advice"],
            "advice_to_learner_policy_ms": d1["advice_to_learner_policy_ms"],
            "policy_to_ack_ms": d1["policy_to_ack_ms"],
            "advice_to_learner_answer_ms": d1["advice_to_learner_answer_ms"],
            "learner_answer_to_policy_ms": d1["learner_answer_to_policy_ms"],
            "policy_put_to_taken_ms": _scaled(
                (d1.get("bus_io") or {}).get("correction_put_to_taken_us"), 1e-3
            ),
            "planning_ms": d1.get("planning"),
            "latency_run": {k: d1[k] for k in ("timing", "bus_io", "rollouts", "fault")},
            "flood_run": {
                k: d2[k] for k in ("timing", "bus_io", "rollouts", "fault", "flood_rate_hz")
            },
            "raw_latency_ms": lat,
        }
    res = {
        "setup": {
            "profile": PROFILE[0],
            "rate_hz": args.rate,
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
            "daemon_sched_fifo": prio,
            "learner_sched_fifo": lprio,
            "advice_per_kernel": args.advice,
            "flood_seconds": args.flood_seconds,
        },
        "kernels": runs,
        "planning_stages_in_process": stages,
    }
    (out / "results.json").write_text(json.dumps(res, indent=1))
    table = render(res)
    (out / "table.md").write_text(table + "\n")
    _plot(out / "latency.png", {k: r["raw_latency_ms"] for k, r in runs.items()})
    print(table)


def render(res: dict) -> str:
    """The tables of a results.json: the kernels side by side."""
    runs, setup = res["kernels"], res["setup"]
    names = list(runs)
    rows = [
        "| measure | " + " | ".join(f"{k}: p50 / p99 / max" for k in names) + " |",
        "|---|" + "---|" * len(names),
    ]

    def line(label: str, cells: list[str]) -> None:
        rows.append(f"| {label} | " + " | ".join(cells) + " |")

    def pmm(d: dict | None, unit: float = 1.0, fmt: str = ".2f") -> str:
        if not d:
            return "–"
        return " / ".join(format(d[k] * unit, fmt) for k in ("p50", "p99", "max"))

    def t3(t: dict, a: str, fmt: str = ".1f") -> str:
        return " / ".join(format(t[f"{a}_{k}_us"], fmt) for k in ("p50", "p99", "max"))

    line(
        "advice → corrected parameters executing (ms)",
        [pmm(r["advice_to_motion_ms"]) for r in runs.values()],
    )
    line(
        "of which advice → learner's corrected policy put (ms)",
        [pmm(r["advice_to_learner_policy_ms"]) for r in runs.values()],
    )
    line(
        "… advice put → the learner's answer (bus, COACH update) (ms)",
        [pmm(r.get("advice_to_learner_answer_ms")) for r in runs.values()],
    )
    line(
        "… the learner's answer → its policy put (journal, encoding) (ms)",
        [pmm(r.get("learner_answer_to_policy_ms")) for r in runs.values()],
    )
    line(
        "of which learner's policy put → daemon's ack (ms)",
        [pmm(r.get("policy_to_ack_ms")) for r in runs.values()],
    )
    line(
        "… policy put → taken by the loop (bus, wait for the cycle) (ms)",
        [pmm(r.get("policy_put_to_taken_ms")) for r in runs.values()],
    )
    line(
        "… planning a correction, submit → ready (ms)",
        [pmm(r.get("planning_ms")) for r in runs.values()],
    )
    from coachd.daemon.planner import THREAD_STAGES

    for stage in THREAD_STAGES:
        line(
            f"… … planner thread: {stage.replace('_', ' ')} (ms)",
            [
                pmm(((r.get("planning_ms") or {}).get("thread_stages_ms") or {}).get(stage))
                for r in runs.values()
            ],
        )
    for run, label in (("latency_run", "latency run"), ("flood_run", "flood run")):
        bus = [r[run]["bus_io"] for r in runs.values()]
        line(
            f"daemon bus I/O per cycle, {label} (µs)",
            [f"{b['p50_us']:.1f} / {b['p99_us']:.1f} / {b['max_us']:.0f}" for b in bus],
        )
        line(
            f"loop lateness, {label} (µs)",
            [t3(r[run]["timing"], "lateness") for r in runs.values()],
        )
        line(
            f"cycle work, {label} (µs)",
            [t3(r[run]["timing"], "work", ".0f") for r in runs.values()],
        )
    rows.append("")
    for k, r in runs.items():
        t1, t2 = r["latency_run"]["timing"], r["flood_run"]["timing"]
        rows.append(
            f"{k}: missed deadlines: latency run {t1['missed_deadlines']} of {t1['cycles']} "
            f"cycles, flood run {t2['missed_deadlines']} of {t2['cycles']} cycles (flood "
            f"{r['flood_run']['flood_rate_hz']:.0f} advices/s); unanswered advices "
            f"{r['unanswered_advice']}; ended by: latency run "
            f"{r['latency_run']['fault'] or 'time'}, flood run {r['flood_run']['fault'] or 'time'}."
        )
    stages = res.get("planning_stages_in_process")
    if stages:
        from coachd.daemon.planner import STAGES

        rows += [
            "",
            "| planning a correction in-process (ms, p50) | job p50 / p99 | "
            + " | ".join(STAGES)
            + " |",
            "|---|---|" + "---|" * len(STAGES),
        ]
        for name, st_ in stages.items():
            rows.append(
                f"| {name} | {st_['job_ms']['p50']:.3f} / {st_['job_ms']['p99']:.3f} | "
                + " | ".join(f"{st_['stage_p50_ms'][k]:.3f}" for k in STAGES)
                + " |"
            )
    rows += [
        "",
        f"{setup['profile']} at {setup['rate_hz']} Hz; SCHED_FIFO daemon "
        f"{setup['daemon_sched_fifo']}, learner main thread {setup['learner_sched_fifo']}; "
        f"load average {setup['loadavg_before'][0]:.1f} before, "
        f"{setup['loadavg_after'][0]:.1f} after.",
        "",
        "| latency run, cycles | kernel | n | lateness p50 / p99 / max (µs) "
        "| work p50 / p99 (µs) | missed |",
        "|---|---|---|---|---|---|",
    ]
    for kind in ("swapped", "after_planning", "other"):
        for name, r in runs.items():
            k = r["latency_run"]["timing"].get("by_kind", {}).get(kind, {})
            if k.get("cycles"):
                rows.append(
                    f"| {kind.replace('_', ' ')} | {name} | {k['cycles']} | "
                    f"{k['lateness_p50_us']:.1f} / {k['lateness_p99_us']:.1f} / "
                    f"{k['lateness_max_us']:.0f} | {k['work_p50_us']:.0f} / "
                    f"{k['work_p99_us']:.0f} | {k['missed']} |"
                )
    return "\n".join(rows)


def _plot(path: Path, by_kernel: dict[str, list[float]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for (name, lat), colour in zip(by_kernel.items(), ("tab:blue", "tab:orange"), strict=False):
        ax.hist(lat, bins=60, color=colour, alpha=0.6, label=name)
        ax.axvline(np.percentile(lat, 99), color=colour, ls="--", label=f"{name} p99")
    ax.set_xlabel("advice put → corrected parameters used by the loop (ms)")
    ax.set_ylabel("advices")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


if __name__ == "__main__":
    main()
