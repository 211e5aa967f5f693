"""KUKA LBR over FRI: wire codec, client session logic and the robot-clocked driver."""

from coachd.drivers.kuka_fri.driver import FriDriver
from coachd.drivers.kuka_fri.messages import (
    Command,
    FriDecodeError,
    FriVersion,
    Monitoring,
    Quality,
    SessionState,
    decode_command,
    decode_monitoring,
    encode_command,
    encode_monitoring,
)

__all__ = [
    "Command",
    "FriDecodeError",
    "FriDriver",
    "FriVersion",
    "Monitoring",
    "Quality",
    "SessionState",
    "decode_command",
    "decode_monitoring",
    "encode_command",
    "encode_monitoring",
]
