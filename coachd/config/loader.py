"""Load a profile: shipped name or file, ``extends:`` chain, ``--set`` overrides, validation.

A profile may start from another (``extends: sim-iiwa`` or a relative path):
mappings merge key by key, anything else is replaced, and a section whose
``type``/``kind`` changes (another driver, another task) is replaced whole.
All problems of all stages are collected and raised together as one
:class:`ProfileError`, each with the file and line it came from.
"""

from __future__ import annotations

import difflib
import os
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from coachd.config.errors import Problem, ProfileError
from coachd.config.schema import Profile
from coachd.config.yaml_source import KeyPath, Origins, ProfileLoader, format_path, read_file

PROFILES_DIR = Path(__file__).resolve().parent / "profiles"
LAB_PROFILES = "/etc/coachd/profiles"  # a lab's own, found by name before the shipped ones
DEFAULT_PROFILE = "sim"
TAGS = ("type", "kind")  # keys that choose a section's variant
OVERRIDE = "--set"


def profile_dirs() -> list[Path]:
    """Where a profile name is looked up: ``$COACHD_PROFILE_PATH`` (or /etc/coachd/profiles),
    then the shipped profiles."""
    lab = os.environ.get("COACHD_PROFILE_PATH", LAB_PROFILES)
    return [*(Path(d) for d in lab.split(os.pathsep) if d), PROFILES_DIR]


def shipped_profiles() -> list[str]:
    return sorted(p.stem for p in PROFILES_DIR.glob("*.yaml"))


def known_profiles() -> list[str]:
    """Every profile name that resolves (the lab's and the shipped)."""
    return sorted({p.stem for d in profile_dirs() for p in d.glob("*.yaml")})


@dataclass(frozen=True)
class LoadedProfile:
    """A validated profile and where it came from."""

    name: str
    files: tuple[Path, ...]  # the named file first, then what it extends
    overrides: tuple[str, ...]
    profile: Profile

    @property
    def path(self) -> Path:
        return self.files[0]

    def resolved(self) -> dict[str, Any]:
        """Every setting with its default filled in (``coachd config show``)."""
        return self.profile.model_dump(mode="json")

    def to_yaml(self) -> str:
        head = f"# profile {self.name} ({self.path})"
        if len(self.files) > 1:
            head += "\n# extends " + " → ".join(str(f) for f in self.files[1:])
        if self.overrides:
            head += "\n# with " + " ".join(f"{OVERRIDE} {o}" for o in self.overrides)
        body = yaml.dump(
            self.resolved(), Dumper=_FlowListDumper, sort_keys=False, allow_unicode=True, width=100
        )
        return f"{head}\n{body}"


class _FlowListDumper(yaml.SafeDumper):
    """Lists of numbers on one line, as a person writes them."""


_FlowListDumper.add_representer(
    list,
    lambda d, v: d.represent_sequence(
        "tag:yaml.org,2002:seq", v, flow_style=not any(isinstance(x, dict | list) for x in v)
    ),
)


def profile_file(
    ref: str | Path, relative_to: Path | None = None, skip: Path | None = None
) -> Path:
    """A profile's file by name (``skip``: not this one — a lab's ``sim`` may extend the
    shipped ``sim``), or ``ref`` as a path."""
    text = str(ref)
    if isinstance(ref, str) and "/" not in text and not text.endswith((".yaml", ".yml")):
        found = [d / f"{text}.yaml" for d in profile_dirs()]
        found = [p.resolve() for p in found if p.is_file() and p.resolve() != skip]
        if found:
            return found[0]
        names = known_profiles()
        hint = difflib.get_close_matches(text, names, n=1)
        guess = f" (did you mean {hint[0]!r}?)" if hint else ""
        reason = f"unknown profile {text!r}{guess}; known: {', '.join(names)}"
        raise ProfileError([Problem("--profile", "", reason)])
    path = Path(text).expanduser()
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    return path.resolve()


def load_profile(ref: str | Path = DEFAULT_PROFILE, overrides: Sequence[str] = ()) -> LoadedProfile:
    """Load and validate a profile; raises :class:`ProfileError` listing every problem."""
    # imported here, not at the top: the checks pull in pinocchio and the learning
    # core, which `coachd --help` and reading the YAML do not need
    from coachd.config.consistency import check_consistency

    path = profile_file(ref)
    data, origins, files, problems = _read_chain(path)
    for text in overrides:
        problems += _apply_override(data, origins, text)
    if not problems:
        try:
            profile = Profile.model_validate(data)
        except ValidationError as exc:
            problems += _schema_problems(exc, data, origins)
        else:
            problems += [_locate(p, origins) for p in check_consistency(profile, files[0])]
    if problems:
        raise ProfileError(problems)
    by_name = path.parent in {d.resolve() for d in profile_dirs()}
    name = path.stem if by_name else str(path)
    return LoadedProfile(name, tuple(files), tuple(overrides), profile)


def resolve(profile: str | LoadedProfile, overrides: tuple[str, ...] = ()) -> LoadedProfile:
    """A profile by name (or an already loaded one), with extra ``--set`` overrides."""
    if isinstance(profile, LoadedProfile):
        if not overrides:
            return profile
        return load_profile(profile.path, [*profile.overrides, *overrides])
    return load_profile(profile, overrides)


# ---- reading and merging


def _read_chain(path: Path) -> tuple[dict[str, Any], Origins, list[Path], list[Problem]]:
    chain: list[Path] = []
    layers: list[tuple[dict[str, Any], Origins]] = []
    problems: list[Problem] = []
    while True:
        if path in chain:
            problems.append(Problem(str(chain[-1]), "extends", f"extends itself via {path}"))
            break
        chain.append(path)
        data, origins, found = read_file(path)
        if found and len(chain) > 1 and not origins:  # the extended file itself is unreadable
            child = layers[-1][1]
            line = child.get(("extends",), (str(chain[-2]), None))[1]
            found = [Problem(str(chain[-2]), "extends", f"{path}: {p.reason}", line) for p in found]
        problems += found
        if found and not origins:
            break
        if not isinstance(data, dict):
            problems.append(Problem(str(path), "", "must be a mapping of sections", 1))
            break
        parent = data.pop("extends", None)
        layers.append((data, origins))
        if parent is None:
            break
        if not isinstance(parent, str):
            line = origins.get(("extends",), (str(path), None))[1]
            problems.append(Problem(str(path), "extends", "must be a profile name or path", line))
            break
        try:
            path = profile_file(parent, relative_to=path.parent, skip=path)
        except ProfileError as exc:
            line = origins.get(("extends",), (str(path), None))[1]
            problems += [Problem(str(chain[-1]), "extends", p.reason, line) for p in exc.problems]
            break
    merged: dict[str, Any] = {}
    where: Origins = {}
    for data, origins in reversed(layers):  # base first
        _merge(merged, data, ())
        where.update(origins)
    return merged, where, chain, problems


def _merge(into: dict[str, Any], layer: dict[str, Any], path: KeyPath) -> None:
    for key, value in layer.items():
        old = into.get(key)
        if isinstance(old, dict) and isinstance(value, dict) and not _variant_changes(old, value):
            _merge(old, value, (*path, key))
        else:
            into[key] = _copy(value)


def _variant_changes(old: dict[str, Any], new: dict[str, Any]) -> bool:
    return any(tag in new and new[tag] != old.get(tag) for tag in TAGS)


def _copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def _apply_override(data: dict[str, Any], origins: Origins, text: str) -> list[Problem]:
    """``key.path=value``; the value is YAML (``[1, 2]``, ``true``, ``1e-3``)."""
    key, sep, raw = text.partition("=")
    steps = tuple(key.strip().split("."))
    if not sep or not all(steps):
        return [Problem(OVERRIDE, key, f"{text!r}: write KEY.PATH=VALUE")]
    try:
        value = yaml.load(raw, Loader=ProfileLoader)
    except yaml.YAMLError as exc:
        return [Problem(OVERRIDE, key, f"value {raw!r} is not valid YAML: {exc}")]
    node = data
    for i, step in enumerate(steps[:-1]):
        child = node.setdefault(step, {})
        if not isinstance(child, dict):
            return [Problem(OVERRIDE, format_path(steps[: i + 1]), "is not a section")]
        node = child
    old = node.get(steps[-1])
    if isinstance(old, dict) and isinstance(value, dict) and not _variant_changes(old, value):
        _merge(old, value, steps)
    else:
        node[steps[-1]] = value
    for p in [p for p in origins if p[: len(steps)] == steps]:
        del origins[p]
    origins[steps] = (OVERRIDE, None)
    return []


# ---- turning pydantic's errors into problems


def _schema_problems(exc: ValidationError, data: Any, origins: Origins) -> list[Problem]:
    groups: dict[KeyPath, list[tuple[KeyPath, dict[str, Any]]]] = {}
    for i, error in enumerate(exc.errors(include_url=False)):
        path, union = _data_path(error["loc"], data)
        if error["type"] in ("union_tag_invalid", "union_tag_not_found"):
            path = (*path, str(error.get("ctx", {}).get("discriminator", "type")).strip("'"))
        groups.setdefault((*union, "|") if union is not None else (i,), []).append((path, error))
    problems: list[Problem] = []
    for key, errors in groups.items():
        if key[-1] == "|" and len(errors) > 1:
            # a union's members: keep those that got past their own type check
            union = key[:-1]
            past = [(p, e) for p, e in errors if len(p) > len(union) or not _type_error(e)]
            errors = past or errors
            if len({p for p, _ in errors}) == 1:
                reasons = dict.fromkeys(_reason(e, data, p) for p, e in errors)
                problems.append(_located(errors[0][0], " or ".join(reasons), origins))
                continue
        problems += [_located(p, _reason(e, data, p), origins) for p, e in errors]
    return problems


def _type_error(error: dict[str, Any]) -> bool:
    return str(error["type"]).endswith("_type")


def _data_path(loc: tuple[str | int, ...], data: Any) -> tuple[KeyPath, KeyPath | None]:
    """pydantic's location → the key path in the file, and the path of a union it crossed."""
    path: list[str | int] = []
    node = data
    union: KeyPath | None = None
    for step in loc:
        if isinstance(node, dict) and isinstance(step, str):
            if step not in node and any(node.get(t) == step for t in TAGS):
                continue  # the variant's tag, not a key
            path.append(step)
            node = node.get(step)
        elif isinstance(node, list) and isinstance(step, int):
            path.append(step)
            node = node[step] if 0 <= step < len(node) else None
        elif union is None:  # a union member's label
            union = tuple(path)
    return tuple(path), union


def _reason(error: dict[str, Any], data: Any, path: KeyPath) -> str:
    kind = error["type"]
    if kind in ("missing", "union_tag_not_found"):
        return "missing (required)"
    if kind == "extra_forbidden":
        known = _known_keys(data, path[:-1])
        hint = difflib.get_close_matches(str(path[-1]), known, n=1)
        reason = "unknown key"
        if hint:
            return f"{reason} (did you mean {hint[0]!r}?)"
        return f"{reason}; known here: {', '.join(known)}" if known else reason
    msg = str(error["msg"]).removeprefix("Input ")
    if kind not in ("union_tag_invalid", "literal_error") and "input" in error:
        msg += f", got {error['input']!r}"
    return msg


def _known_keys(data: Any, path: KeyPath) -> list[str]:
    model: type[BaseModel] | None = Profile
    node = data
    for step in path:
        if model is None or not isinstance(step, str) or step not in model.model_fields:
            return []
        node = node.get(step) if isinstance(node, dict) else None
        model = _section_model(model.model_fields[step].annotation, node)
    return list(model.model_fields) if model is not None else []


def _section_model(annotation: Any, node: Any) -> type[BaseModel] | None:
    """The section class an annotation allows for this data (a union picked by its tag)."""
    candidates = []
    stack = [annotation]
    while stack:
        a = stack.pop()
        if isinstance(a, type) and issubclass(a, BaseModel):
            candidates.append(a)
        elif isinstance(a, types.UnionType) or typing.get_origin(a) is not None:
            stack += typing.get_args(a)
    for c in candidates:
        tag = next((t for t in TAGS if t in c.model_fields), None)
        if tag is None or (isinstance(node, dict) and _tag_value(c, tag) == node.get(tag)):
            return c
    return None


def _tag_value(model: type[BaseModel], tag: str) -> Any:
    return typing.get_args(model.model_fields[tag].annotation)[0]


def _located(path: KeyPath, reason: str, origins: Origins) -> Problem:
    for n in range(len(path), -1, -1):
        if path[:n] in origins:
            file, line = origins[path[:n]]
            return Problem(file, format_path(path), reason, line)
    return Problem("?", format_path(path), reason)


def _locate(problem: Problem, origins: Origins) -> Problem:
    """A consistency problem (key path only) gets its file and line."""
    steps: list[str | int] = []
    for part in problem.path.replace("[", ".[").split("."):
        if part.startswith("["):
            steps.append(int(part[1:-1]))
        elif part:
            steps.append(part)
    return _located(tuple(steps), problem.reason, origins)
