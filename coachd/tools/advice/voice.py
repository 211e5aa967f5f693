"""``coachd advise voice``: spoken corrections, offline (pocketsphinx, its shipped English model).

Audio (16 kHz mono; the microphone through ``sounddevice``, or a WAV file)
is cut into utterances by an energy voice-activity detector — speech is
10 ms frames ``onset_db`` above a running noise floor, ended by
``hangover`` s of quiet — and each utterance is decoded against a fixed
grammar of command words. A fixed grammar forces any speech onto some
command, so by default an utterance must start with the wake word
("robot left", "robot start"): a forced match rarely also begins with it.
``--no-wake-word`` is for a microphone gated by a push-to-talk switch.
Over-long utterances are not commands and are dropped.

Commands that make the robot move ("start", "arm") are only sent after a
second utterance, "robot confirm", within :data:`CONFIRM_WINDOW` s: one
misheard word (the benchmark heard "stop" as "start") cannot move the arm.
"stop" and "emergency" are sent at once, and cancel a pending "start".
The client says which words do nothing on this task (no third axis on a
planar one), when no daemon or learner listens, and when the input is
digital silence (a muted or unplugged microphone).
"""

from __future__ import annotations

import logging
import math
import time
import wave
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coachd.bus.session import BusConfig, open_bus, wait_for
from coachd.errors import ParameterError, UnavailableError
from coachd.launch.signals import interrupt_on_signals
from coachd.tools.advice.client import AdviceClient

log = logging.getLogger("coachd.voice")
RATE = 16_000
FRAME = 160  # 10 ms

# word → ("advice", axis, sign) or ("command", name)
WORDS: dict[str, tuple[Any, ...]] = {
    "left": ("advice", 0, -1),
    "right": ("advice", 0, +1),
    "up": ("advice", 1, +1),
    "higher": ("advice", 1, +1),
    "down": ("advice", 1, -1),
    "lower": ("advice", 1, -1),
    "forward": ("advice", 2, +1),
    "back": ("advice", 2, -1),
    "start": ("command", "start"),
    "stop": ("command", "stop"),
    "arm": ("command", "arm"),
    "disarm": ("command", "disarm"),
    "emergency": ("command", "estop"),
    "guidance on": ("command", "guidance_on"),
    "guidance off": ("command", "guidance_off"),
    "confirm": ("confirm",),
}
WAKE_WORD = "robot"
NEEDS_CONFIRMATION = ("start", "arm")  # they make the robot move
CONFIRM_WINDOW = 4.0  # s of audio between the command and "confirm"
SILENCE_FRAMES = 200  # 2 s of all-zero samples: the input is dead, not quiet


def grammar(wake_word: str | None) -> str:
    alts = " | ".join(WORDS)
    prefix = f"{wake_word} " if wake_word else ""
    return f"#JSGF V1.0;\ngrammar coachd;\npublic <command> = {prefix}( {alts} );\n"


@dataclass(frozen=True)
class VadConfig:
    onset_db: float = 10.0  # above the noise floor: speech
    offset_db: float = 6.0  # below this above the floor for ``hangover``: end of speech
    hangover: float = 0.3
    min_speech: float = 0.15  # shorter bursts are clicks
    max_speech: float = 2.5  # longer is conversation, not a command
    preroll: float = 0.2
    floor_adapt: float = 0.05  # per quiet frame, toward the frame energy


class EnergyVad:
    """Frames in → complete utterances out (numpy int16 arrays)."""

    def __init__(self, config: VadConfig | None = None):
        self.c = config or VadConfig()
        self.floor: float | None = None
        self._pre: list[np.ndarray] = []
        self._speech: list[np.ndarray] = []
        self._quiet = 0
        self._in_speech = False

    def feed(self, frame: np.ndarray) -> np.ndarray | None:
        c = self.c
        x = frame.astype(np.float64)
        energy = 10.0 * np.log10(np.mean(x * x) + 1.0)
        if energy == 0.0 and not self._in_speech:
            # digital silence (a muted input, the zeros around a clean WAV) is no noise floor:
            # from it, the first real room noise would count as speech that never ends
            return None
        if self.floor is None:
            self.floor = energy
        above = energy - self.floor
        if not self._in_speech:
            self._pre.append(frame)
            if len(self._pre) > round(c.preroll * RATE / FRAME):
                self._pre.pop(0)
            if above >= c.onset_db:
                self._in_speech = True
                self._speech = list(self._pre)
                self._quiet = 0
            else:  # track the floor only in quiet (speech would raise it)
                self.floor += c.floor_adapt * (energy - self.floor)
            return None
        self._speech.append(frame)
        self._quiet = self._quiet + 1 if above < c.offset_db else 0
        if self._quiet * FRAME / RATE < c.hangover:
            return None
        self._in_speech = False
        self._pre = []
        audio = np.concatenate(self._speech)
        speech_s = audio.size / RATE - c.hangover - c.preroll
        if not c.min_speech <= speech_s <= c.max_speech:
            log.info("dropped a %.2f s sound (not a command's length)", speech_s)
            return None
        return audio


class Recogniser:
    def __init__(
        self,
        wake_word: str | None = WAKE_WORD,
        *,
        min_wake: float = 0.2,
        min_wake_score: float = -4.0,
    ):
        from pocketsphinx import Config, Decoder

        config = Config(lm=None, samprate=RATE, loglevel="FATAL")
        self.decoder = Decoder(config)
        self.decoder.add_jsgf_string("coachd", grammar(wake_word))
        self.decoder.activate_search("coachd")
        self.wake_word = wake_word
        self.min_wake = min_wake
        self.min_wake_score = min_wake_score

    def recognise(self, audio: np.ndarray) -> str | None:
        d = self.decoder
        d.start_utt()
        d.process_raw(audio.astype("<i2").tobytes(), False, True)
        d.end_utt()
        hyp = d.hyp()
        if hyp is None or not hyp.hypstr:
            return None
        text = hyp.hypstr.strip()
        if self.wake_word:
            if not text.startswith(self.wake_word + " ") or not self._wake_word_heard():
                return None
            text = text[len(self.wake_word) + 1 :]
        return text if text in WORDS else None

    def _wake_word_heard(self) -> bool:
        """The grammar forces a wake word onto any speech; was it really said?

        Its segment must last ``min_wake`` s and score at least ``min_wake_score``
        (natural log of the acoustic likelihood per 10 ms frame): a forced
        alignment squeezes it into a few badly matching frames.
        """
        for seg in self.decoder.seg():
            if seg.word.split("(")[0] != self.wake_word:
                continue
            n = seg.end_frame - seg.start_frame + 1
            if n * FRAME / RATE < self.min_wake or seg.ascore <= 0.0:
                return False
            return math.log(seg.ascore) / n >= self.min_wake_score
        return False


def read_wav(path: Path) -> np.ndarray:
    """A WAV file as 16 kHz mono int16 (averaged channels, resampled if needed)."""
    with wave.open(str(path)) as w:
        if w.getsampwidth() != 2:
            raise ParameterError(f"{path}: need 16-bit PCM, got {8 * w.getsampwidth()}-bit")
        rate, ch = w.getframerate(), w.getnchannels()
        x = np.frombuffer(w.readframes(w.getnframes()), dtype="<i2").astype(np.float64)
    x = x.reshape(-1, ch).mean(axis=1)
    if rate != RATE:
        x = resample(x, rate, RATE)
    return np.clip(np.round(x), -32768, 32767).astype(np.int16)


def resample(x: np.ndarray, rate: int, to: int) -> np.ndarray:
    """Band-limited resampling of a whole recording (FFT: truncate or zero-pad the spectrum)."""
    n_out = round(x.size * to / rate)
    spectrum = np.fft.rfft(x)
    keep = min(spectrum.size, n_out // 2 + 1)
    out = np.fft.irfft(spectrum[:keep], n_out)
    return out * (n_out / x.size)


def frames(audio: np.ndarray) -> Iterator[np.ndarray]:
    for i in range(0, audio.size - FRAME + 1, FRAME):
        yield audio[i : i + FRAME]


def recognise_stream(
    chunks: Iterator[np.ndarray], recogniser: Recogniser, vad: EnergyVad | None = None
) -> Iterator[tuple[str, float]]:
    """Commands (text, seconds of audio when speech ended) from a stream of frames."""
    vad = vad or EnergyVad()
    for n, frame in enumerate(chunks, start=1):
        utt = vad.feed(frame)
        if utt is not None:
            text = recogniser.recognise(utt)
            if text is not None:
                yield text, n * FRAME / RATE


def unused_words(n_task: int) -> list[str]:
    """Advice words for axes this task does not have (said once at start-up)."""
    return [w for w, spec in WORDS.items() if spec[0] == "advice" and spec[1] >= n_task]


@dataclass
class Confirmer:
    """Moving commands wait for "confirm"; stop and e-stop never wait."""

    window: float = CONFIRM_WINDOW
    pending: str | None = None
    since: float = 0.0

    def hear(self, text: str, at: float) -> tuple[str | None, str]:
        """(what to act on now or None, what to tell the person)."""
        if text == "confirm":
            if self.pending is not None and at - self.since <= self.window:
                word, self.pending = self.pending, None
                return word, f"confirmed: {word}"
            self.pending = None
            return None, "nothing to confirm"
        if WORDS[text] == ("command", text) and text in NEEDS_CONFIRMATION:
            self.pending, self.since = text, at
            return None, f"say 'robot confirm' within {self.window:.0f} s to {text}"
        if self.pending is not None:  # anything else (stop above all) cancels the pending
            cancelled, self.pending = self.pending, None
            return text, f"{cancelled} cancelled"
        return text, ""


def act(client: AdviceClient, text: str) -> str:
    """Send what ``text`` means; returns what was done, in words."""
    spec = WORDS[text]
    if spec[0] == "advice":
        _, axis, sign = spec
        if axis >= client.n_task:
            return f"'{text}' does nothing on this task ({client.n_task} axes)"
        h = np.zeros(client.n_task, dtype=np.int8)
        h[axis] = sign
        return f"advice {text}" if client.advise(h) else f"{text}: rate-limited"
    client.command(spec[1])
    return f"command {spec[1]}"


def listeners(client: AdviceClient) -> str:
    """Empty when both daemon and learner listen; else who does not (liveliness)."""
    alive = (("daemon", client.daemon_alive), ("learner", client.learner_alive))
    down = [name for name, up in alive if not up]
    return f"no {' or '.join(down)} listening: nothing will happen" if down else ""


class SilenceWatch:
    """Warns once per stretch of digital silence (exact zeros: a dead input, not a quiet room)."""

    def __init__(self, frames: int = SILENCE_FRAMES):
        self.frames = frames
        self.run = 0

    def feed(self, frame: np.ndarray) -> bool:
        """True once, when a stretch of zeros reaches ``frames``."""
        self.run = self.run + 1 if not np.any(frame) else 0
        return self.run == self.frames


def input_device(spec: str | None) -> int | None:
    """``--device``: an index, or (part of) a name of an input device; None: the default."""
    sd = _sounddevice()
    if spec is None:
        return None
    devices = [(i, d) for i, d in enumerate(sd.query_devices()) if d["max_input_channels"] > 0]
    if spec.isdigit() and any(i == int(spec) for i, _ in devices):
        return int(spec)
    named = [i for i, d in devices if spec.lower() in d["name"].lower()]
    if len(named) == 1:
        return named[0]
    listed = "; ".join(f"{i}: {d['name']}" for i, d in devices) or "none"
    why = "matches several" if named else "is not one"
    raise UnavailableError(f"--device {spec!r} {why} of the input devices ({listed})")


def _sounddevice() -> Any:
    try:
        import sounddevice as sd
    except OSError as exc:  # the PortAudio library itself is missing
        raise UnavailableError(
            f"the microphone needs PortAudio ({exc}): apt-get install libportaudio2, "
            "or give a recording with --file WAV"
        ) from None
    return sd


def microphone(device: int | None = None) -> Iterator[np.ndarray]:
    sd = _sounddevice()
    try:
        stream = sd.RawInputStream(
            samplerate=RATE, channels=1, dtype="int16", blocksize=FRAME, device=device
        )
    except (sd.PortAudioError, ValueError) as exc:
        which = "the default input" if device is None else f"input device {device}"
        raise UnavailableError(
            f"cannot open {which} as a 16 kHz microphone ({str(exc).splitlines()[0]}); "
            "choose one with --device NAME|INDEX (`python -m sounddevice` lists them)"
        ) from None
    with stream:
        while True:
            data, _ = stream.read(FRAME)
            yield np.frombuffer(bytes(data), dtype="<i2")


def run_voice(
    bus: BusConfig,
    dims: Any,
    *,
    file: Path | None,
    wake_word: str | None,
    device: str | None = None,
) -> dict[str, Any]:
    rec = Recogniser(wake_word)
    source = frames(read_wav(file)) if file is not None else microphone(input_device(device))
    heard: list[str] = []
    confirm = Confirmer()
    silence = SilenceWatch()
    with open_bus(bus, "client", dims) as session:
        client = AdviceClient(session, "voice")
        unused = unused_words(client.n_task)
        if unused:
            print(f"on this task these words do nothing: {', '.join(unused)}", flush=True)
        wait_for(lambda: client.daemon_alive and client.learner_alive, 1.0)
        if nobody := listeners(client):
            print(f"warning: {nobody} (is `coachd daemon` / `coachd learner` running?)")

        def watched() -> Iterator[np.ndarray]:
            for frame in source:
                if silence.feed(frame):
                    print("warning: the input is digital silence (muted or unplugged?)")
                yield frame

        try:
            for text, at in recognise_stream(watched(), rec):
                heard.append(text)
                word, note = confirm.hear(text, at)
                did = act(client, word) if word is not None else ""
                warn = listeners(client) if word is not None else ""
                line = " | ".join(x for x in (f"heard: {text}", note, did, warn) if x)
                print(line, flush=True)
        except KeyboardInterrupt:
            pass
        time.sleep(0.2)  # let the last reliable puts leave
    return {"heard": heard, "sent": client.sent, "commands": client.commands}


def main(args: Any) -> int:
    with interrupt_on_signals():
        return _main(args)


def _main(args: Any) -> int:
    import json

    from coachd.config.cli import profile_from_args
    from coachd.wiring import bus_config, profile_dims

    profile = profile_from_args(args)
    result = run_voice(
        bus_config(profile.profile, args.bus),
        profile_dims(profile),
        file=Path(args.file) if args.file else None,
        wake_word=None if args.no_wake_word else WAKE_WORD,
        device=args.device,
    )
    print(json.dumps(result))
    return 0
