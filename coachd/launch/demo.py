"""``coachd demo``: the whole system on the simulated arm, end to end.

Starts, as separate processes talking only over Zenoh on loopback: the
control daemon (MuJoCo, ``--mode auto``), the learner (hybrid PI² + COACH,
checkpointing into the run folder) and the simulated teacher. It follows
the learner's progress with a progress bar, and when the learner has done
its roll-outs it stops everything in order (the daemon last, ramping the
arm to standstill), writes the learning curve and a summary into the run
folder and prints it. Ctrl-C stops the same way.

Results are never lost (:mod:`coachd.launch.run_folder`): a run folder that
holds a run is only reused with ``resume`` (continuing its checkpoint), and
a process that fails — exits non-zero, or a learner that ran no roll-out —
is named with the last line of its log in ``summary["failures"]``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coachd.bus.messages import Event, Progress
from coachd.bus.session import open_bus
from coachd.config.cli import profile_argv
from coachd.config.loader import load_profile
from coachd.errors import CoachdError
from coachd.launch.processes import ProcessGroup, coachd_command, free_port
from coachd.launch.run_folder import checkpoint_rollouts, claim_run_folder, last_line
from coachd.launch.signals import interrupt_on_signals
from coachd.learner.setup import learning_setup
from coachd.wiring import bus_config

SKILL_FILE = "learned.skill.json"  # what the run learned (coachd skill show/replay FILE)

# the daemon asks for SCHED_FIFO as on a lab PC (a note, not an error, where not permitted):
# without it four processes starting at once on two cores can stall its loop 10 ms
RT = ("--realtime-priority", "50")


@dataclass(frozen=True)
class DemoOptions:
    out: Path
    profile: str = "sim"  # a shipped name or a profile file
    overrides: tuple[str, ...] = ()  # --set KEY=VALUE
    rollouts: int = 40
    seed: int = 0
    method: str | None = None  # None: the task's default (hybrid; COACH for letters)
    endpoint: str = ""  # "" → a free loopback port of its own
    progress_bar: bool = True
    record: bool = True  # the Rerun recorder, writing recording.rrd into the run folder
    timeout: float = 900.0
    resume: bool = False  # continue the checkpoint in ``out`` (else ``out`` must hold no run)


class ProcessFailure(CoachdError):
    """A process of the demo stopped or never came up."""

    def __init__(self, name: str, reason: str):
        super().__init__(f"{name}: {reason}")
        self.name, self.reason = name, reason


def run_system_demo(opts: DemoOptions) -> dict[str, Any]:
    with interrupt_on_signals():
        return _run(opts)


def _run(opts: DemoOptions) -> dict[str, Any]:
    loaded = load_profile(opts.profile, opts.overrides)
    setup = learning_setup(loaded)
    opts = dataclasses.replace(opts, method=opts.method or setup.default_method)
    done = 0
    if opts.resume:  # refused before anything starts or moves
        done = checkpoint_rollouts(opts.out / "checkpoint.npz", setup.profile, str(opts.method))
    out = claim_run_folder(opts.out, resume=opts.resume)
    endpoint = opts.endpoint or f"tcp/127.0.0.1:{free_port()}"
    bus_args = ["--bus", endpoint]
    group = ProcessGroup(out / "logs")
    profile_args = profile_argv(loaded)
    history: list[Progress] = []
    events: list[str] = []
    interrupted = False
    fault: str | None = None
    failures: dict[str, str] = {}
    t0 = time.monotonic()
    try:
        group.start(
            "daemon",
            coachd_command("daemon", *profile_args, "--mode", "auto", *RT, *bus_args),
        )
        with open_bus(bus_config(loaded.profile, endpoint), "client", setup.dims) as bus:
            daemons = bus.presence("daemon")
            box = bus.mailbox(Progress, Event)
            _await(lambda: daemons.poll() or daemons.alive, 30.0, group, "daemon")
            if opts.record:
                group.start(
                    "recorder",
                    coachd_command(
                        "record",
                        *profile_args,
                        "--save",
                        str(out / "recording.rrd"),
                        *bus_args,
                    ),
                )
                recorders = bus.presence("recorder")
                _await(
                    lambda: recorders.poll() or recorders.alive,
                    30.0,
                    group,
                    "recorder",
                    optional=True,
                )
            group.start(
                "learner",
                coachd_command(
                    "learner",
                    *profile_args,
                    "--method",
                    str(opts.method),
                    "--seed",
                    str(opts.seed),
                    "--rollouts",
                    str(done + opts.rollouts),
                    "--checkpoint",
                    str(out / "checkpoint.npz"),
                    "--skill",
                    str(out / SKILL_FILE),
                    *bus_args,
                ),
            )
            if opts.method != "ps":
                group.start(
                    "teacher",
                    coachd_command(
                        "advise",
                        "teacher",
                        *profile_args,
                        "--seed",
                        str(opts.seed),
                        *bus_args,
                    ),
                )
            bar = _bar(opts) if opts.progress_bar else None
            learner = group.get("learner")
            deadline = t0 + opts.timeout
            while learner.running and time.monotonic() < deadline:
                msg = box.get(0.2)
                if isinstance(msg, Progress) and msg.completed:
                    history.append(msg)
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix_str(_progress_line(msg))
                elif isinstance(msg, Event):
                    events.append(f"{msg.kind}: {msg.detail}")
                    if msg.kind == "fault":
                        fault = msg.detail
                        break
                if not group.get("daemon").running:
                    raise ProcessFailure("daemon", "stopped during the run")
            while (msg := box.get(0.3)) is not None:  # the last progress message
                if isinstance(msg, Progress) and msg.completed:
                    history.append(msg)
                    if bar is not None:
                        bar.update(1)
            if bar is not None:
                bar.close()
    except KeyboardInterrupt:
        interrupted = True
    except ProcessFailure as exc:
        failures[exc.name] = exc.reason
    finally:
        # who ended on its own (the rest is stopped now, and may exit non-zero for that)
        ended = {c.name for c in group.children if not c.running}
        codes = group.stop_all()
    failed = [c for c in group.children if codes.get(c.name, 0) != 0 and not interrupted]
    own = [c for c in failed if c.name in ended]
    for child in own or ([] if failures else failed):
        why = f"exited {codes[child.name]}: {last_line(child.stderr)}"
        earlier = failures.get(child.name)
        failures[child.name] = f"{earlier}; {why}" if earlier else why
    if not (history or interrupted or fault or failures) and "learner" in codes:
        log = group.get("learner").stderr
        failures["learner"] = f"ran no roll-out ({log}: {last_line(log)})"
    summary = _report(opts, out, history, events, codes, interrupted, fault, time.monotonic() - t0)
    summary["out"] = str(out)
    summary["failures"] = failures
    summary["resumed_after"] = done
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def _progress_line(msg: Progress) -> str:
    if "caught" in msg.components:  # a tracked task (ball-in-a-cup): costs are −rewards
        caught = "caught" if msg.components["caught"] else "missed"
        return (
            f"roll-out cost {msg.rollout_cost:.3f} ({caught}), policy {msg.policy_cost:.3f}, "
            f"{msg.mode}, {msg.corrections} corrections"
        )
    return (
        f"cost {msg.policy_cost / msg.initial_cost:.3f}× initial, "
        f"{msg.mode}, {msg.corrections} corrections"
    )


def _await(
    predicate: Any, timeout: float, group: ProcessGroup, name: str, *, optional: bool = False
) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if not group.get(name).running:
            if optional:  # e.g. no Rerun: the rest of the system runs without a recording
                return
            raise ProcessFailure(name, "exited before it came up")
        if time.monotonic() > end:
            raise ProcessFailure(name, f"did not come up within {timeout:.0f} s")
        time.sleep(0.05)


def _bar(opts: DemoOptions) -> Any:
    from tqdm import tqdm

    return tqdm(total=opts.rollouts, unit="roll-out", desc=f"{opts.method} on {opts.profile}")


def _report(
    opts: DemoOptions,
    out: Path,
    history: list[Progress],
    events: list[str],
    codes: dict[str, int],
    interrupted: bool,
    fault: str | None,
    wall: float,
) -> dict[str, Any]:
    initial = history[0].initial_cost if history else float("nan")
    # a task without cost (advice only) costs 0 throughout: its relative cost stays 1
    rel = np.array([h.policy_cost / h.initial_cost if h.initial_cost else 1.0 for h in history])
    reached = np.nonzero(rel <= 0.05)[0]
    daemon = _json_out(out / "logs" / "daemon.out")
    learner = _json_out(out / "logs" / "learner.out")
    summary = {
        "profile": opts.profile,
        "overrides": list(opts.overrides),
        "method": opts.method,
        "seed": opts.seed,
        "rollouts": len(history),
        "interrupted": interrupted,
        "fault": fault,
        "wall_time_s": wall,
        "initial_cost": initial,
        "final_relative_cost": float(rel[-1]) if rel.size else None,
        "rollouts_to_95": int(reached[0]) + 1 if reached.size else None,
        "corrections": [h.corrections for h in history],
        "modes": [h.mode for h in history],
        "relative_cost": rel.tolist(),
        "exit_codes": codes,
        "recording": str(out / "recording.rrd") if (out / "recording.rrd").exists() else None,
        "skill": str(out / SKILL_FILE) if (out / SKILL_FILE).exists() else None,
        "daemon": None
        if daemon is None
        else {k: daemon.get(k) for k in ("rollouts", "completed", "phase", "fault", "bus_io")},
        "learner": learner,
        "events": events[-50:],
    }
    if history and all("caught" in h.components for h in history):
        # a tracked task (ball-in-a-cup): what the tracker saw, per roll-out
        caught = [bool(h.components["caught"]) for h in history]
        summary["rollout_cost"] = [h.rollout_cost for h in history]
        summary["policy_cost"] = [h.policy_cost for h in history]
        summary["caught"] = caught
        summary["first_catch"] = caught.index(True) + 1 if any(caught) else None
        summary["peak_height"] = [h.components.get("peak_height") for h in history]
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if rel.size:
        summary["plot"] = str(_plot(out / "learning_curve.png", rel, history, opts))
    return summary


def _json_out(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _plot(path: Path, rel: np.ndarray, history: list[Progress], opts: DemoOptions) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.arange(1, rel.size + 1)
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(6.4, 5.0), dpi=120, sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    if all("caught" in h.components for h in history):  # costs are −rewards in [−1, 0]
        cost = np.array([h.rollout_cost for h in history])
        caught = np.array([bool(h.components["caught"]) for h in history])
        ax.plot(x, [h.policy_cost for h in history], color="tab:red", label="noise-free policy")
        ax.plot(x, cost, color="tab:gray", marker=".", lw=0.5, label="roll-out (tracked)")
        ax.plot(x[caught], cost[caught], "o", color="tab:green", label="caught")
        ax.set_ylabel("cost (−reward, eq. 9-10)")
    else:
        ax.plot(x, np.maximum(rel, 1e-6), color="tab:red", marker=".", label="noise-free policy")
        ax.set_yscale("log")
        ax.set_ylabel("cost / initial cost")
    ax.set_title(f"{opts.method} on {opts.profile} over the bus (seed {opts.seed})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    coach = np.array([h.mode == "coach" for h in history])
    corr = np.array([h.corrections for h in history])
    ax2.bar(x[coach], corr[coach], color="tab:orange", label="COACH roll-out")
    ax2.bar(x[~coach], corr[~coach], color="tab:blue", label="PS roll-out")
    ax2.set_xlabel("roll-outs")
    ax2.set_ylabel("corrections")
    ax2.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"{s['method']} on {s['profile']}: {s['rollouts']} roll-outs in {s['wall_time_s']:.0f} s"
        + (" (interrupted)" if s["interrupted"] else ""),
    ]
    if s.get("caught") is not None:
        caught = s["caught"]
        costs = s["rollout_cost"]
        lines.append("roll-out | cost | caught")
        marks = [n for n in (1, 5, 10, 15, 20, 30, 40, 60, 100) if n <= len(costs)]
        yes = {True: "yes", False: "no"}
        lines += [f"{n:>8} | {costs[n - 1]:.3f} | {yes[caught[n - 1]]}" for n in marks]
        first = s["first_catch"]
        lines.append(
            f"{sum(caught)} of {len(caught)} roll-outs caught the ball"
            + (f", the first at roll-out {first}" if first else "")
        )
        lines.append(
            f"noise-free policy cost: {s['initial_cost']:.3f} → {s['policy_cost'][-1]:.3f}"
            " (−1 = the ball through the rim's centre)"
        )
        lines.append(
            f"corrections: {sum(s['corrections'])} in "
            f"{sum(m == 'coach' for m in s['modes'])} COACH roll-outs"
        )
    elif s["final_relative_cost"] is not None:
        rel = s["relative_cost"]
        marks = [n for n in (1, 5, 10, 20, 30, 40, 60, 100) if n <= len(rel)]
        lines.append("roll-out | cost / initial")
        lines += [f"{n:>8} | {rel[n - 1]:.4f}" for n in marks]
        hit = s["rollouts_to_95"]
        lines.append(
            f"95 % reduction after {hit} roll-outs" if hit else "95 % reduction not reached"
        )
        lines.append(
            f"corrections: {sum(s['corrections'])} in "
            f"{sum(m == 'coach' for m in s['modes'])} COACH roll-outs"
        )
    d = s.get("daemon") or {}
    if d:
        lines.append(
            f"daemon: {d.get('completed')} roll-outs completed, ended {d.get('phase')}, "
            f"fault {d.get('fault')}"
        )
    lines.append(f"exit codes: {s['exit_codes']}")
    for name, why in (s.get("failures") or {}).items():
        lines.append(f"FAILED {name}: {why}")
    if s.get("recording"):
        lines.append(f"recording: {s['recording']} (rerun {s['recording']})")
    if s.get("skill"):
        lines.append(f"skill: {s['skill']} (coachd skill replay {s['skill']})")
    return "\n".join(lines)
