"""Bus messages: every kind round-trips; every kind of bad input is refused with its reason."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

from coachd.bus import messages as m
from coachd.bus.schema import BusMessageError, Dims, decode, encode
from coachd.bus.session import BusConfig, open_bus, wait_for
from coachd.launch.processes import free_port

DIMS = Dims(n_joints=2, n_task=2, n_dims=2, n_basis=10, max_samples=1000)


def samples() -> list[m.Message]:
    z2 = np.zeros(2)
    n = 5
    return [
        m.State(
            phase="executing",
            rollout=3,
            executing=True,
            rollout_time=0.25,
            sample=120,
            robot_time=12.5,
            version=7,
            q=np.array([0.1, 0.2]),
            q_target=z2,
            q_command=z2,
            x_task=np.array([0.5, 0.4]),
            lateness_us=3.5,
            missed=0,
            fault="",
            learner_alive=True,
        ),
        m.Advice(h=np.array([1, -1], dtype=np.int8), pressed_at=time.time(), source="keyboard"),
        m.Command(name="estop"),
        m.Policy(version=4, rollout=2, mode="coach", correction=True, weights=np.ones((2, 10))),
        m.PolicyAck(version=4, accepted=False, reason="joint 0 reaches 3.2 rad"),
        m.Rollout(
            index=1,
            completed=True,
            period=0.002,
            t=np.arange(n) * 0.002,
            version=np.full(n, 4, dtype=np.int64),
            settling=np.array([False] * 4 + [True]),
            q=np.zeros((n, 2)),
            q_target=np.zeros((n, 2)),
            q_command=np.zeros((n, 2)),
            x_task=np.zeros((n, 2)),
            lateness_ns=np.zeros(n, dtype=np.int64),
            events=("velocity/clamped at 0.1: joint 0",),
        ),
        m.Event(kind="fault", phase="fault", detail="e-stop"),
        m.Plan(version=12, rollout=5, mode="ps"),
        m.Progress(
            rollout=5,
            updates=1,
            mode="ps",
            completed=True,
            rollout_cost=10.0,
            policy_cost=5.0,
            initial_cost=20.0,
            corrections=0,
            guidance=False,
            version=9,
            components={"via_point": 4.0, "acceleration": 1.0},
        ),
    ]


@pytest.mark.parametrize("msg", samples(), ids=lambda x: x.KIND)
def test_every_message_round_trips(msg: m.Message) -> None:
    got = decode(type(msg), encode(msg, "test-1", 3, 1.5), DIMS)
    assert (got.sender, got.seq, got.stamp) == ("test-1", 3, 1.5)
    for f in msg.FIELDS:
        a, b = getattr(msg, f.name), getattr(got, f.name)
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype or f.type == "array"
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b


def _envelope(msg: m.Message) -> dict:
    return msgpack.unpackb(encode(msg, "s", 1, 1.0), raw=False)


def _pack(env: dict) -> bytes:
    return msgpack.packb(env, use_bin_type=True)


def _policy() -> m.Policy:
    return m.Policy(version=2, rollout=0, mode="ps", correction=False, weights=np.ones((2, 10)))


def _nan_weights(env: dict) -> None:
    w = np.ones((2, 10))
    w[1, 3] = np.nan
    env["body"]["weights"]["data"] = w.tobytes()


def _shape(env: dict) -> None:
    env["body"]["weights"]["shape"] = [2, 9]
    env["body"]["weights"]["data"] = np.ones((2, 9)).tobytes()


BAD = [
    ("not msgpack", lambda env: None, b"\xc1\xff garbage", "not a msgpack message"),
    ("wrong version", lambda env: env.update(version=2), None, "schema version 2"),
    ("wrong kind", lambda env: env.update(kind="state"), None, "says it is 'state'"),
    ("no seq", lambda env: env.pop("seq"), None, "envelope lacks ['seq']"),
    ("NaN stamp", lambda env: env.update(stamp=float("nan")), None, "stamp must be a finite"),
    ("unknown field", lambda env: env["body"].update(extra=1), None, "unknown field(s) ['extra']"),
    ("missing field", lambda env: env["body"].pop("mode"), None, "policy.mode: missing"),
    ("bad choice", lambda env: env["body"].update(mode="random"), None, "'random' is not one of"),
    ("negative version", lambda env: env["body"].update(version=-1), None, "outside"),
    ("float for int", lambda env: env["body"].update(version=2.5), None, "expected an integer"),
    ("NaN in array", _nan_weights, None, "policy.weights: contains NaN or Inf"),
    ("wrong shape", _shape, None, "shape [2, 9], expected [2, 10]"),
    (
        "wrong dtype",
        lambda env: env["body"]["weights"].update(dtype="<f4"),
        None,
        "dtype '<f4', expected '<f8'",
    ),
    (
        "short data",
        lambda env: env["body"]["weights"].update(data=b"\x00" * 8),
        None,
        "data length does not match",
    ),
]


@pytest.mark.parametrize("name,mutate,raw,reason", BAD, ids=[b[0] for b in BAD])
def test_bad_policy_messages_are_refused_with_the_reason(name, mutate, raw, reason) -> None:
    if raw is None:
        env = _envelope(_policy())
        mutate(env)
        raw = _pack(env)
    with pytest.raises(BusMessageError) as err:
        decode(m.Policy, raw, DIMS)
    assert reason in str(err.value)


def test_oversized_and_out_of_range_messages_are_refused() -> None:
    big = m.Policy(version=2, rollout=0, mode="ps", correction=False, weights=np.ones((2, 10)))
    payload = encode(big, "s", 1, 1.0) + b"\x00" * m.Policy.MAX_BYTES
    with pytest.raises(BusMessageError, match="more than"):
        decode(m.Policy, payload, DIMS)
    adv = _envelope(m.Advice(h=np.array([1, 0], dtype=np.int8), pressed_at=1.0))
    adv["body"]["h"]["data"] = np.array([2, 0], dtype=np.int8).tobytes()
    with pytest.raises(BusMessageError, match="above 1"):
        decode(m.Advice, _pack(adv), DIMS)
    rec = _envelope(samples()[5])
    rec["body"]["q"] = {
        "dtype": "<f8",
        "shape": [2000, 2],
        "data": np.zeros((2000, 2)).tobytes(),
    }
    with pytest.raises(BusMessageError, match="shape"):
        decode(m.Rollout, _pack(rec), DIMS)  # longer than max_samples
    rec = _envelope(samples()[5])
    rec["body"]["q"] = {"dtype": "<f8", "shape": [4, 2], "data": np.zeros((4, 2)).tobytes()}
    with pytest.raises(BusMessageError, match="4 rows, t 5"):
        decode(m.Rollout, _pack(rec), DIMS)


def test_receivers_drop_replays_and_count_rejections() -> None:
    cfg = BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}")
    with open_bus(cfg, "daemon", DIMS) as a, open_bus(cfg, "client", DIMS) as b:
        inbox = a.inbox(m.Command)
        box = a.mailbox(m.Advice)
        assert wait_for(lambda: b.presence("daemon").poll(), 5.0)
        time.sleep(0.2)
        good = encode(m.Command(name="arm"), "op-1", 5, time.time())
        b.put_raw(m.Command, good)
        b.put_raw(m.Command, good)  # same seq again: a replay
        b.put_raw(m.Command, b"junk")
        b.send(m.Advice(h=np.array([0, 1], dtype=np.int8), pressed_at=time.time()))
        got = []
        assert wait_for(lambda: got.extend(inbox.poll()) or inbox.rejected >= 2, 5.0)
        assert [c.name for c in got] == ["arm"]
        assert "replay" in inbox.last_reason or "msgpack" in inbox.last_reason
        adv = box.get(5.0)
        assert isinstance(adv, m.Advice) and adv.h.tolist() == [0, 1]


def test_default_session_is_loopback_only() -> None:
    cfg = BusConfig()
    daemon = cfg.zenoh_config("daemon")
    client = cfg.zenoh_config("client")
    assert daemon.get_json("scouting/multicast/enabled") == "false"
    assert "127.0.0.1" in daemon.get_json("listen/endpoints")
    assert "0.0.0.0" not in client.get_json("listen/endpoints")


def test_protocol_doc_is_generated_from_the_declarations() -> None:
    from pathlib import Path

    from coachd.bus.protocol_doc import render

    doc = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
    assert doc.read_text() == render(), (
        "regenerate: python -m coachd.bus.protocol_doc > docs/protocol.md"
    )


def test_the_stop_key_has_the_real_time_priority_to_itself() -> None:
    """Zenoh serves each priority as its own queue on every hop: nothing queues before a stop."""
    import zenoh

    cfg = BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}")
    with open_bus(cfg, "daemon", Dims(2, 2, 2, 10)) as bus:
        kinds = [cls for cls in vars(m).values() if isinstance(cls, type) and hasattr(cls, "KIND")]
        kinds = [cls for cls in kinds if cls is not m.Message and cls.KIND]
        assert m.Policy in kinds and m.Command in kinds and m.Advice in kinds
        for cls in kinds:
            assert bus.publisher(cls).priority != zenoh.Priority.REAL_TIME, cls.KIND
        bus.send(m.Command(name="estop"))
        stop = bus._stop_publisher()
        assert stop.priority == zenoh.Priority.REAL_TIME
        assert stop.congestion_control == zenoh.CongestionControl.BLOCK
