"""Advice clients end to end: a real pty, synthetic evdev events, speech from audio files."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pexpect
import pytest
from evdev import InputEvent, ecodes

from coachd.bus.messages import (
    Advice,
    AdviceResult,
    Command,
    Event,
    Plan,
    Policy,
    PolicyAck,
    Progress,
    State,
)
from coachd.bus.schema import Dims
from coachd.bus.session import BusConfig, open_bus, wait_for
from coachd.config.loader import load_profile
from coachd.errors import EX_UNAVAILABLE
from coachd.launch.processes import ProcessGroup, coachd_command, free_port
from coachd.tools.advice.client import AdviceClient, RateLimit
from coachd.tools.advice.gamepad import GamepadMapper, GamepadMapping, apply, controls, press
from coachd.tools.advice.keyboard import KeyboardClient, KeyDecoder, screen_lines
from coachd.tools.advice.voice import (
    RATE,
    Confirmer,
    Recogniser,
    SilenceWatch,
    frames,
    read_wav,
    recognise_stream,
    unused_words,
)
from coachd.wiring import bus_config, profile_dims

DIMS = Dims(2, 2, 2, 10)
VOICE = Path(__file__).parent / "data" / "voice"


def _listen(bus):
    box = bus.mailbox(Advice, Command)
    got: list = []

    def drain(timeout: float = 0.05) -> list:
        while (msg := box.get(timeout)) is not None:
            got.append(msg)
        return got

    return drain


def test_key_decoder_joins_split_escape_sequences() -> None:
    d = KeyDecoder()
    assert d.feed("a\x1b[") == ["a"]
    assert d.feed("Aw ") == ["\x1b[A", "w", " "]


class Terminal:
    """A child process in a real pty, its output fed through a terminal emulator (pyte)."""

    def __init__(self, argv: list[str], rows: int, cols: int):
        import pyte

        self.screen = pyte.Screen(cols, rows)
        self.stream = pyte.ByteStream(self.screen)
        env = {**os.environ, "TERM": "xterm-256color", "LANG": "C.UTF-8", "LC_ALL": "C.UTF-8"}
        self.child = pexpect.spawn(argv[0], argv[1:], dimensions=(rows, cols), env=env)
        self.child.delaybeforesend = None

    def pump(self, seconds: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while True:
            try:
                self.stream.feed(self.child.read_nonblocking(65536, timeout=0.05))
            except pexpect.TIMEOUT:
                pass
            except pexpect.EOF:
                return
            if time.monotonic() >= end:
                return

    def text(self) -> str:
        return "\n".join(self.screen.display)

    def wait_for(self, *needles: str, timeout: float = 30.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pump(0.1)
            if all(n in self.text() for n in needles):
                return self.text()
        raise AssertionError(f"never saw {needles} on the screen:\n{self.text()}")

    def close(self) -> None:
        self.child.close(force=True)


@pytest.fixture
def terminal():
    opened: list[Terminal] = []

    def spawn(argv: list[str], rows: int = 24, cols: int = 80) -> Terminal:
        opened.append(Terminal(argv, rows, cols))
        return opened[-1]

    yield spawn
    for t in opened:  # whatever happened in the test
        t.close()


def _state(phase: str, version: int, fault: str = "") -> State:
    z = np.zeros(2)
    return State(
        phase=phase,
        rollout=33,
        executing=phase == "executing",
        rollout_time=0.4,
        sample=200,
        robot_time=10.0,
        version=version,
        q=z,
        q_target=z,
        q_command=z,
        x_task=z,
        lateness_us=10.0,
        missed=0,
        fault=fault,
        learner_alive=True,
    )


def _progress(rollout: int, cost: float) -> Progress:
    return Progress(
        rollout=rollout,
        updates=rollout // 5,
        mode="coach",
        completed=True,
        rollout_cost=cost,
        policy_cost=cost,
        initial_cost=1.0,
        corrections=1,
        guidance=False,
        version=rollout,
    )


@pytest.mark.timeout(120)
@pytest.mark.parametrize("size", [(24, 80), (50, 200)])
def test_keyboard_screen_in_a_real_pty_tells_what_became_of_each_press(terminal, size) -> None:
    """The test plays daemon and learner: it answers each press as they do."""
    rows, cols = size
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = BusConfig(endpoint=endpoint)
    with open_bus(cfg, "daemon", DIMS) as daemon, open_bus(cfg, "learner", DIMS) as learner:
        drain = _listen(daemon)
        argv = [sys.executable, "-m", "coachd.cli", "advise", "keyboard", "--bus", endpoint]
        term = terminal(argv, rows, cols)
        term.wait_for("coachd keyboard", "daemon up", "learner up")
        learner.send(
            Policy(version=7, rollout=31, mode="coach", correction=False, weights=np.zeros((2, 10)))
        )
        for i, cost in enumerate([1.0, 0.5, 0.09, 0.07]):
            learner.send(_progress(i + 1, cost))
        deadline = time.monotonic() + 30
        seen: list = []
        while time.monotonic() < deadline and len(seen) < 3:
            daemon.send(_state("executing", 7))
            term.wait_for("roll-out 31 · COACH", timeout=30) if not seen else term.pump(0.05)
            if not seen:
                for key in ("\x1b[D", " ", "g"):
                    term.child.send(key)
            for msg in drain()[len(seen) :]:
                seen.append(msg)
                if isinstance(msg, Advice):
                    learner.send(
                        AdviceResult(
                            pressed_at=msg.pressed_at,
                            source=msg.source,
                            outcome="applied",
                            rollout=31,
                            mode="coach",
                            detail="credited at 0.41 s",
                        )
                    )
                elif msg.name == "start":
                    daemon.send(
                        Event(
                            kind="refused",
                            phase="executing",
                            detail="start ignored in state executing",
                        )
                    )
                elif msg.name == "guidance_on":
                    learner.send(Event(kind="guidance", detail="on"))
        screen = term.wait_for("applied", "REFUSED", "Guidance  on")
        lines = screen.splitlines()
        assert lines[0].startswith("coachd keyboard")  # nothing scrolled
        assert "EXECUTING" in screen and "roll-out 31 · COACH" in screen  # the learner's number
        assert "0.07× initial" in screen and "▁" in screen and "█" in screen  # log sparkline
        press = {line.split()[1]: line for line in lines if line.startswith("  ") and ":" in line}
        assert "applied" in press["left"] and "credited at 0.41 s" in press["left"]
        assert "start ignored in state executing" in press["start"]
        assert "applied" in press["guidance"]
        assert "r arm  space start" in lines[-2] + lines[-1]  # the keys, at the bottom
        before = term.text()
        term.pump(0.5)  # no new input: the screen stays as it is (nothing scrolls or blinks)
        assert term.text().splitlines()[:3] == before.splitlines()[:3]
        daemon.send(_state("fault", 7, fault="e-stop"))
        term.wait_for("FAULT", "press R to re-arm")
        daemon.send(_state("armed", 7))
        term.wait_for("press space to start")
        term.child.send("q")
        term.child.expect(pexpect.EOF, timeout=10)
    msgs = drain()
    assert [m.h.tolist() for m in msgs if isinstance(m, Advice)] == [[-1, 0]]
    assert [m.name for m in msgs if isinstance(m, Command)] == ["start", "guidance_on"]


@pytest.mark.timeout(180)
def test_keyboard_screen_with_a_real_daemon_and_learner_says_refused_and_applied(
    terminal, tmp_path: Path
) -> None:
    """On sim-ball-in-cup (MuJoCo with cup, string and ball): a person teaches it by hand."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    group = ProcessGroup(tmp_path / "logs")
    profile = ("--profile", "sim-ball-in-cup", "--bus", endpoint)
    try:
        group.start("daemon", coachd_command("daemon", *profile))
        # COACH: every roll-out takes corrections (the hybrid's first is PS)
        group.start("learner", coachd_command("learner", *profile, "--method", "coach"))
        argv = [sys.executable, "-m", "coachd.cli", "advise", "keyboard", *profile]
        term = terminal(argv)
        term.wait_for("daemon up", "learner up", "DISARMED", "press r to arm", timeout=90)
        term.child.send(" ")  # start before arming: the daemon ignores it, and says so
        term.wait_for("start ignored in state disarmed")
        term.child.send("\x1b[D")  # no roll-out runs: the learner drops it, and says so
        term.wait_for("no roll-out running")
        term.child.send("g")
        term.wait_for("guidance on ")
        term.child.send("r")
        term.wait_for("ARMED", "now armed", "press space to start")
        term.wait_for("z/c back/forward")  # the task's three axes
        term.child.send(" ")
        term.wait_for("EXECUTING", "advise now", timeout=60)
        # mid-swing, past the credit window's 0.5 s: the learner credits it and says when
        term.wait_for(" 1.", timeout=30)  # the roll-out clock, seconds into the movement
        term.child.send("\x1b[D")
        screen = term.wait_for("credited at", timeout=30)
        assert next(ln for ln in screen.splitlines() if "credited at" in ln).split()[1] == "left"
        # the policy's cost (−reward, eq. 9-10: the demonstration tosses the ball above the
        # rim) as it is: a ratio to the initial cost means nothing for a negative cost
        screen = term.wait_for("Cost      -0.", timeout=60)
        assert "× initial" not in screen
        term.child.send("q")
        term.child.expect(pexpect.EOF, timeout=10)
    finally:
        group.stop_all()


def test_the_view_names_the_rollout_the_learner_told_it_until_the_next_policy() -> None:
    with open_bus(BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}"), "client", DIMS) as bus:
        view = KeyboardClient(AdviceClient(bus, "keyboard"))
        w = np.zeros((2, 10))
        view.observe(_state("executing", 6))
        assert view.rollout() is None  # started mid-roll-out: its policies went out before
        view.observe(Plan(version=5, rollout=3, mode="ps"))  # the learner's answer to it
        assert view.rollout() == (3, "ps")
        view.observe(Policy(version=8, rollout=4, mode="coach", correction=False, weights=w))
        assert view.rollout() == (3, "ps")  # the daemon runs 6 still
        view.observe(_state("executing", 8))
        assert view.rollout() == (4, "coach")
        view.observe(_state("executing", 9))  # a correction of roll-out 4 (its policy missed)
        assert view.rollout() == (4, "coach")
        view.observe(_state("executing", 4))  # before the plan it was told
        assert view.rollout() is None


@pytest.mark.timeout(120)
def test_a_press_as_soon_as_the_learner_is_up_is_answered(tmp_path: Path) -> None:
    """The learner shows itself only once it listens and has planned: on sim-ball-in-cup it
    first simulates the starting policy (about 1 s), and a press in that time went to no one."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    profile = ("--profile", "sim-ball-in-cup", "--bus", endpoint)
    group = ProcessGroup(tmp_path / "logs")
    loaded = load_profile("sim-ball-in-cup")
    cfg, dims = bus_config(loaded.profile, endpoint), profile_dims(loaded)  # robot "iiwa"
    # the test hosts the bus (as a daemon that never shows itself) and presses as a client
    with open_bus(cfg, "daemon", dims, announce=False), open_bus(cfg, "client", dims) as bus:
        client = AdviceClient(bus, "keyboard")
        answers = bus.mailbox(AdviceResult)
        try:
            group.start("learner", coachd_command("learner", *profile))
            assert wait_for(lambda: client.learner_alive, 90), "the learner never came up"
            assert client.advise([-1, 0, 0], time.time())  # at once, as a person might
            answer = answers.get(10.0)
        finally:
            group.stop_all()
    assert isinstance(answer, AdviceResult), "a press once the learner was up got no answer"
    assert (answer.outcome, answer.detail) == ("refused", "no roll-out running")


@pytest.mark.timeout(180)
def test_a_keyboard_started_after_the_rollouts_policy_went_out_names_the_rollout(
    terminal, tmp_path: Path
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # a roll-out long enough to start a keyboard during it (the profile's is 0.5 s)
    profile = ("--profile", "sim", "--bus", endpoint, "--set", "primitive.duration=30")
    group = ProcessGroup(tmp_path / "logs")
    try:
        group.start("daemon", coachd_command("daemon", *profile))
        group.start("learner", coachd_command("learner", *profile, "--method", "coach"))
        dims = profile_dims(load_profile("sim", ["primitive.duration=30"]))
        with open_bus(BusConfig(endpoint=endpoint), "client", dims) as bus:
            client = AdviceClient(bus, "test")
            box = bus.mailbox(State, PolicyAck)

            def seen(until: Callable[[object], bool], timeout: float = 90) -> bool:
                end = time.monotonic() + timeout
                while time.monotonic() < end:
                    msg = box.get(0.1)
                    if msg is not None and until(msg):
                        return True
                return False

            assert seen(lambda m: isinstance(m, PolicyAck) and m.accepted), "no policy taken"
            client.command("arm")
            assert seen(lambda m: isinstance(m, State) and m.phase == "armed")
            client.command("start")
            # roll-out 0 runs: its policy was published before the keyboard started
            assert seen(lambda m: isinstance(m, State) and m.phase == "executing")
        argv = [sys.executable, "-m", "coachd.cli", "advise", "keyboard", *profile]
        term = terminal(argv)
        screen = term.wait_for("learner up", "EXECUTING", "roll-out 0 · COACH", timeout=25)
        assert "roll-out –" not in screen
        term.child.send("q")
        term.child.expect(pexpect.EOF, timeout=10)
    finally:
        group.stop_all()


def _ev(kind: int, code: int, value: int) -> InputEvent:
    return InputEvent(0, 0, kind, code, value)


def test_gamepad_mapping_of_synthetic_evdev_events() -> None:
    mapper = GamepadMapper(GamepadMapping(repeat_interval=0.25), n_task=2)
    abs_, key = ecodes.EV_ABS, ecodes.EV_KEY
    seq = [
        (_ev(abs_, ecodes.ABS_HAT0X, -1), 0.0),  # d-pad left
        (_ev(abs_, ecodes.ABS_HAT0X, 0), 0.1),
        (_ev(abs_, ecodes.ABS_HAT0Y, -1), 0.2),  # d-pad up: +y
        (_ev(abs_, ecodes.ABS_Y, -10_000), 0.3),  # stick a little up: below threshold
        (_ev(abs_, ecodes.ABS_X, 30_000), 0.4),  # stick right, past threshold
        (_ev(abs_, ecodes.ABS_X, 31_000), 0.45),  # still held: no new advice
        (_ev(key, ecodes.BTN_SOUTH, 1), 0.5),  # press
        (_ev(key, ecodes.BTN_SOUTH, 0), 0.55),  # release: nothing
        (_ev(key, ecodes.BTN_NORTH, 1), 0.6),
        (_ev(key, ecodes.BTN_MODE, 1), 0.7),
        (_ev(ecodes.EV_SYN, 0, 0), 0.7),
    ]
    actions = []
    for ev, t in seq:
        actions += mapper.handle(ev, now=t)
    got = [(k, v.tolist() if k == "advice" else v) for k, v in actions]
    assert got == [
        ("advice", [-1, 0]),
        ("advice", [0, 1]),
        ("advice", [1, 0]),
        ("command", "start"),
        ("command", "guidance_on"),
        ("command", "estop"),
    ]
    # held directions repeat: HAT0Y up since 0.2 and stick right since 0.4
    rep = mapper.tick(now=0.7)
    assert sorted(a[1].tolist() for a in rep) == [[0, 1], [1, 0]]
    assert mapper.tick(now=0.75) == []


def test_gamepad_view_names_the_pads_controls_and_what_became_of_each_press() -> None:
    """The keyboard's full-screen view, fed by the pad, with the pad's controls in words."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = BusConfig(endpoint=endpoint)
    with (
        open_bus(cfg, "daemon", DIMS) as daemon,
        open_bus(cfg, "learner", DIMS) as learner,
        open_bus(cfg, "client", DIMS) as pad,
    ):
        drain = _listen(daemon)
        view = KeyboardClient(AdviceClient(pad, "gamepad"), controls(GamepadMapping(), 2))
        box = pad.mailbox(State, Event, Policy, AdviceResult)
        assert wait_for(lambda: view.client.daemon_alive and view.client.learner_alive, 5.0)
        time.sleep(0.2)  # routes

        def pump(seconds: float) -> None:
            end = time.monotonic() + seconds
            while (msg := box.get(max(end - time.monotonic(), 0.0))) is not None:
                view.observe(msg)

        daemon.send(_state("disarmed", 0))
        pump(0.3)
        assert view.hint() == "disarmed: press west to arm"  # the pad's button, not a key
        learner.send(
            Policy(version=7, rollout=31, mode="coach", correction=False, weights=np.zeros((2, 10)))
        )
        daemon.send(_state("executing", 7))
        pump(0.3)
        mapper = GamepadMapper(GamepadMapping(), 2)
        press(view, mapper.handle(InputEvent(0, 0, ecodes.EV_ABS, ecodes.ABS_HAT0X, -1)))
        press(view, mapper.handle(InputEvent(0, 0, ecodes.EV_KEY, ecodes.BTN_NORTH, 1)))
        assert wait_for(lambda: len(drain()) >= 2, 5.0)
        advice = next(m for m in drain() if isinstance(m, Advice))
        learner.send(
            AdviceResult(
                pressed_at=advice.pressed_at,
                source="gamepad",
                outcome="applied",
                rollout=31,
                mode="coach",
                detail="credited at 0.41 s",
            )
        )
        pump(0.5)
        view.tick()
        screens = {size: screen_lines(view, *size, endpoint) for size in ((24, 80), (50, 200))}
    for (rows, cols), shown in screens.items():
        lines = [text for _, text in shown]
        assert len(lines) < rows and all(len(line) < cols for line in lines)  # fits, no wrap
        screen = "\n".join(lines)
        assert lines[0].startswith("coachd gamepad") and "roll-out 31 · COACH" in screen
        assert "advise now: d-pad/left stick left/right   d-pad/left stick down/up" in screen
        assert "Guidance  on" in screen  # pressed north: guidance_on was sent
        rows_of = [line for line in lines if line.startswith("  ") and ":" in line]
        by_words = {line.split()[1]: line for line in rows_of}
        assert "applied" in by_words["left"] and "credited at 0.41 s" in by_words["left"]
        assert "south start  east stop  west arm  north guidance" in lines[-1]


def test_gamepad_mapping_rejects_unknown_codes_and_commands(tmp_path: Path) -> None:
    bad = tmp_path / "pad.yaml"
    bad.write_text("buttons: {BTN_SOUTH: fly}\n")
    with pytest.raises(Exception, match="unknown command 'fly'"):
        GamepadMapping.from_yaml(bad)
    bad.write_text("hats: {ABS_NOPE: [0, 1]}\n")
    with pytest.raises(Exception, match="ABS_NOPE"):
        GamepadMapping.from_yaml(bad)
    bad.write_text("treshold: 0.4\n")
    with pytest.raises(Exception, match="treshold"):
        GamepadMapping.from_yaml(bad)


def test_gamepad_actions_reach_the_bus_rate_limited() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = BusConfig(endpoint=endpoint)
    with open_bus(cfg, "daemon", DIMS) as daemon, open_bus(cfg, "client", DIMS) as pad:
        drain = _listen(daemon)
        client = AdviceClient(pad, "gamepad", RateLimit(rate=5.0, burst=3))
        assert wait_for(lambda: client.daemon_alive, 5.0)
        time.sleep(0.2)
        mapper = GamepadMapper(GamepadMapping(), 2)
        for i in range(10):  # a jittery d-pad: ten presses at once
            apply(client, mapper.handle(_ev(ecodes.EV_ABS, ecodes.ABS_HAT0X, 1), now=i))
            apply(client, mapper.handle(_ev(ecodes.EV_ABS, ecodes.ABS_HAT0X, 0), now=i))
        assert wait_for(lambda: len(drain()) >= 3, 5.0)
        time.sleep(0.3)
        assert len(drain()) == 3 and client.limited == 7


def _noisy(clean: np.ndarray, rng: np.random.Generator, snr_db: float = 20.0) -> np.ndarray:
    """Speech between pauses with coloured background noise (digital silence confuses it)."""
    x = clean.astype(float)
    pause = np.zeros(int(0.6 * RATE))
    sig = np.concatenate([pause, x, pause])
    noise = np.convolve(rng.normal(size=sig.size), np.ones(8) / 8, mode="same")
    noise *= np.sqrt(np.mean(x**2) / np.mean(noise**2) / 10 ** (snr_db / 10))
    return np.clip(sig + noise, -32768, 32767).astype(np.int16)


def test_voice_recognises_spoken_commands_in_noise() -> None:
    rec = Recogniser()
    right = total = 0
    for seed in range(3):
        rng = np.random.default_rng(seed)
        for wav in sorted(VOICE.glob("robot_*.wav")):
            heard = [t for t, _ in recognise_stream(frames(_noisy(read_wav(wav), rng)), rec)]
            total += 1
            right += heard == [wav.stem.removeprefix("robot_").replace("_", " ")]
        # a command without the wake word is not forced onto "robot left"
        alone = list(recognise_stream(frames(_noisy(read_wav(VOICE / "left_only.wav"), rng)), rec))
        assert alone == []
    assert right / total >= 0.75, f"{right}/{total} recognised"
    # noise alone is never a command
    rng = np.random.default_rng(9)
    hiss = (rng.normal(size=3 * RATE) * 300).astype(np.int16)
    assert list(recognise_stream(frames(hiss), rec)) == []


def test_moving_commands_wait_for_confirm_and_stop_never_waits() -> None:
    c = Confirmer(window=4.0)
    assert c.hear("start", 1.0)[0] is None  # a lone "start" (or a misheard "stop") moves nothing
    assert c.hear("confirm", 2.0) == ("start", "confirmed: start")
    assert c.hear("arm", 3.0)[0] is None
    assert c.hear("confirm", 8.0)[0] is None  # too late: nothing
    c.hear("start", 9.0)
    assert c.hear("stop", 9.5) == ("stop", "start cancelled")  # stop at once, start dropped
    assert c.hear("confirm", 10.0)[0] is None
    assert c.hear("emergency", 11.0)[0] == "emergency"
    assert unused_words(2) == ["forward", "back"] and unused_words(3) == []


def test_digital_silence_is_told_once_per_stretch() -> None:
    watch = SilenceWatch(frames=5)
    zeros, hiss = np.zeros(160, np.int16), np.ones(160, np.int16)
    told = [watch.feed(f) for f in [zeros] * 7 + [hiss] + [zeros] * 5]
    assert told == [False] * 4 + [True, False, False, False] + [False] * 4 + [True]


def test_voice_client_names_a_missing_input_device() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "coachd.cli", "advise", "voice", "--device", "no-such-mic"],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == EX_UNAVAILABLE, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "--device 'no-such-mic'" in proc.stderr or "PortAudio" in proc.stderr


@pytest.mark.timeout(120)
def test_voice_client_process_turns_a_recording_into_bus_messages(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    # "start" alone is held (no confirm follows "left"); "start" + "confirm" is sent; stop at once
    words = ("left", "start", "up", "start", "confirm", "stop")
    audio = np.concatenate([_noisy(read_wav(VOICE / f"robot_{w}.wav"), rng) for w in words])
    audio = np.concatenate([np.zeros(3 * RATE, np.int16), audio])  # a muted start: warned
    import wave

    path = tmp_path / "session.wav"
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(RATE)
        w.writeframes(audio.tobytes())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_bus(BusConfig(endpoint=endpoint), "daemon", DIMS) as bus:
        drain = _listen(bus)
        argv = ["advise", "voice", "--file", str(path), "--bus", endpoint]
        out = subprocess.run(
            [sys.executable, "-m", "coachd.cli", *argv],
            capture_output=True,
            text=True,
            timeout=90,
        )
        assert out.returncode == 0, out.stderr
        assert wait_for(lambda: len(drain()) >= 4, 5.0), out.stdout
    msgs = drain()
    assert [m.h.tolist() for m in msgs if isinstance(m, Advice)] == [[-1, 0], [0, 1]]
    assert [m.name for m in msgs if isinstance(m, Command)] == ["start", "stop"]
    said = out.stdout
    assert "these words do nothing: forward, back" in said
    assert "no learner listening" in said  # only a daemon here
    assert "digital silence" in said
    assert "say 'robot confirm' within 4 s to start" in said and "confirmed: start" in said
