"""Identities on the bus from Zenoh's own mechanisms: user/password, mutual TLS, access control.

Who sent a message is what the *session* proved, never a field of the
message. In a secured set-up there is one hub — ``coachd router``, or the
daemon when it listens itself — and every other process is a Zenoh client
of it (no listener, no gossip), so all traffic passes the hub's checks:

* ``transport/auth/usrpwd``: each process logs in as ``<robot>-<role>``
  with its own password; the hub checks against its dictionary;
* ``transport/link/tls`` with ``enable_mtls``: each process shows a
  certificate of the lab's CA whose common name is that same identity;
* ``access_control`` on the hub, deny by default: only the learner may put
  policies, only operators (role ``client``) commands, stops and advice,
  only the daemon state, acks and roll-out records, only motion capture
  (role ``tracker``) and the daemon's simulated scene observations; the
  recorder only subscribes. Every rule names ``coachd/<robot>/…``, so robots are told
  apart by key prefix and one robot's learner cannot steer another.

``coachd security init`` (:mod:`coachd.bus.credentials`) writes the CA, the
certificates, keys and passwords this module expects, all 0600.
"""

from __future__ import annotations

import ipaddress
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from coachd.errors import NotRetriedError

# what each role may publish, below coachd/<robot>/ (subscribing is open to every identity)
PUTS = {
    # observation: a simulated scene's motion capture
    "daemon": ("state", "event", "policy/ack", "rollout", "observation"),
    "learner": ("policy", "learner/progress", "learner/advice_result", "learner/plan", "event"),
    "client": ("command", "stop", "advice", "event"),
    # a motion-capture bridge: its frames are the cost of a roll-out, so no operator may forge them
    "tracker": ("observation",),
    "recorder": (),
}
ROLES = tuple(PUTS)
HUB_ROLES = ("router", "daemon")
_LIVELINESS = ("liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
_SUBSCRIBE = ("declare_subscriber", *_LIVELINESS)


class BusSecurityError(NotRetriedError):
    """The bus security settings are incomplete or would expose the robot."""


@dataclass(frozen=True)
class BusSecurity:
    credentials: str = ""  # folder written by `coachd security init`; "" → no security
    usrpwd: bool = True  # user/password authentication
    tls: bool = True  # TLS with mutual (certificate) authentication
    acl: bool = True  # access control on the hub
    robots: tuple[str, ...] = ()  # more robots the hub serves (their identities and keys)
    insecure: bool = False  # allow a non-loopback listener without TLS and access control

    @property
    def enabled(self) -> bool:
        return bool(self.credentials)

    @property
    def folder(self) -> Path:
        return Path(self.credentials)

    def identity(self, robot: str, role: str) -> str:
        return "router" if role == "router" else f"{robot}-{role}"

    def file(self, name: str) -> str:
        path = self.folder / name
        if not path.is_file():
            raise BusSecurityError(
                f"bus.security.credentials: {path} is missing (run `coachd security init`, "
                "and copy each machine the files of its roles)"
            )
        return str(path)

    def zenoh_settings(self, robot: str, role: str, hub: bool) -> dict[str, Any]:
        """Config key → value for Zenoh (``insert_json5`` each)."""
        out: dict[str, Any] = {}
        ident = self.identity(robot, role)
        if self.usrpwd:
            auth: dict[str, str] = {}
            if hub:
                auth["dictionary_file"] = self.file("users.txt")
            if role != "router":
                auth["user"] = ident
                auth["password"] = Path(self.file(f"{ident}.password")).read_text().strip()
            out["transport/auth/usrpwd"] = auth
        if self.tls:
            tls: dict[str, Any] = {
                "root_ca_certificate": self.file("ca.pem"),
                "enable_mtls": True,
                "verify_name_on_connect": True,
                "connect_certificate": self.file(f"{ident}.pem"),
                "connect_private_key": self.file(f"{ident}.key"),
            }
            if hub:
                tls["listen_certificate"] = self.file(f"{ident}.pem")
                tls["listen_private_key"] = self.file(f"{ident}.key")
            out["transport/link/tls"] = tls
        if hub and self.acl:
            out["access_control"] = self.access_control((robot, *self.robots))
        return out

    def access_control(self, robots: tuple[str, ...]) -> dict[str, Any]:
        """The hub's rules: deny by default, each identity allowed what its role needs."""
        rules: list[dict[str, Any]] = []
        subjects: list[dict[str, Any]] = []
        policies: list[dict[str, Any]] = []
        for robot in dict.fromkeys(robots):
            prefix = f"coachd/{robot}"
            for role, puts in PUTS.items():
                ident = self.identity(robot, role)
                subject: dict[str, Any] = {"id": ident}
                if self.usrpwd:
                    subject["usernames"] = [ident]
                if self.tls:
                    subject["cert_common_names"] = [ident]
                subjects.append(subject)
                allowed = [
                    {
                        "id": f"{ident}-subscribe",
                        "messages": list(_SUBSCRIBE),
                        "flows": ["ingress", "egress"],
                        "permission": "allow",
                        "key_exprs": [f"{prefix}/**"],
                    },
                    {  # what the hub forwards to it
                        "id": f"{ident}-receive",
                        "messages": ["put"],
                        "flows": ["egress"],
                        "permission": "allow",
                        "key_exprs": [f"{prefix}/**"],
                    },
                    {  # its own liveliness token only
                        "id": f"{ident}-alive",
                        "messages": ["liveliness_token"],
                        "flows": ["ingress"],
                        "permission": "allow",
                        "key_exprs": [f"{prefix}/alive/{role}/*"],
                    },
                ]
                if puts:
                    allowed.append(
                        {
                            "id": f"{ident}-put",
                            "messages": ["put"],
                            "flows": ["ingress"],
                            "permission": "allow",
                            "key_exprs": [f"{prefix}/{k}" for k in puts],
                        }
                    )
                rules.extend(allowed)
                policies.append({"rules": [r["id"] for r in allowed], "subjects": [ident]})
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }


def is_loopback(endpoint: str) -> bool:
    """``tcp/127.0.0.1:7447`` yes; ``tcp/0.0.0.0:7447``, ``tcp/lab-pc:7447`` no."""
    m = re.match(r"^[a-z]+/\[?([^\]]+?)\]?:\d+", endpoint)
    if m is None:
        return False
    host = m.group(1)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def with_scheme(endpoint: str, tls: bool) -> str:
    """TLS endpoints are ``tls/host:port``; the profile may name them ``tcp/…`` either way."""
    if tls and endpoint.startswith("tcp/"):
        return "tls/" + endpoint[4:]
    return endpoint


def settings_json(settings: dict[str, Any]) -> dict[str, str]:
    return {k: json.dumps(v) for k, v in settings.items()}
