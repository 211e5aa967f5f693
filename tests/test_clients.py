"""Advice clients end to end: a real pty, synthetic evdev events, speech from audio files."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pexpect
import pytest
from evdev import InputEvent, ecodes

from coachd.bus.messages import Advice, Command
from coachd.bus.schema import Dims
from coachd.bus.session import BusConfig, open_bus, wait_for
from coachd.launch.processes import free_port
from coachd.tools.advice_client import AdviceClient, RateLimit
from coachd.tools.gamepad import GamepadMapper, GamepadMapping, apply
from coachd.tools.keyboard import KeyDecoder
from coachd.tools.voice import RATE, Recogniser, frames, read_wav, recognise_stream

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


@pytest.mark.timeout(120)
def test_keyboard_client_in_a_real_pty_sends_advice_and_commands() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_bus(BusConfig(endpoint=endpoint), "daemon", DIMS) as bus:
        drain = _listen(bus)
        child = pexpect.spawn(
            sys.executable,
            ["-m", "coachd.cli", "advise", "keyboard", "--bus", endpoint],
            encoding="utf-8",
            timeout=60,
        )
        child.delaybeforesend = None
        try:
            child.expect("coachd keyboard")
            child.expect("daemon up")  # the status line sees our liveliness token
            child.expect("learner DOWN")
            for key in ("\x1b[D", "w", "r", " ", "g", "e"):
                child.send(key)
                time.sleep(0.15)
            assert wait_for(lambda: len(drain()) >= 6, 10.0)
            child.send("q")
            child.expect(pexpect.EOF)
        finally:
            child.close(force=True)
    msgs = drain()
    advice = [m.h.tolist() for m in msgs if isinstance(m, Advice)]
    commands = [m.name for m in msgs if isinstance(m, Command)]
    assert advice == [[-1, 0], [0, 1]]
    assert commands == ["arm", "start", "guidance_on", "estop"]
    assert all(m.source == "keyboard" for m in msgs if isinstance(m, Advice))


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


@pytest.mark.timeout(120)
def test_voice_client_process_turns_a_recording_into_bus_messages(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    audio = np.concatenate(
        [_noisy(read_wav(VOICE / f"robot_{w}.wav"), rng) for w in ("left", "up", "stop")]
    )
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
        assert wait_for(lambda: len(drain()) >= 3, 5.0), out.stdout
    msgs = drain()
    assert [m.h.tolist() for m in msgs if isinstance(m, Advice)] == [[-1, 0], [0, 1]]
    assert [m.name for m in msgs if isinstance(m, Command)] == ["stop"]
