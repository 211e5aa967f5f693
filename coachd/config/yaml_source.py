"""Read profile YAML keeping where each key was written (file, line).

PyYAML's safe loader is used with two changes a profile needs: a duplicate
key is a problem instead of silently keeping the last, and ``1e-3`` is a
float (YAML 1.1 wants ``1.0e-3``, which nobody types).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from coachd.config.errors import Problem

KeyPath = tuple[str | int, ...]
Origins = dict[KeyPath, tuple[str, int | None]]


class ProfileLoader(yaml.SafeLoader):
    pass


ProfileLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def format_path(path: KeyPath) -> str:
    out = ""
    for step in path:
        out += f"[{step}]" if isinstance(step, int) else (f".{step}" if out else str(step))
    return out


def read_yaml(text: str, file: str) -> tuple[Any, Origins, list[Problem]]:
    """The document as plain data, the line of every key path, and the problems found."""
    origins: Origins = {}
    problems: list[Problem] = []
    loader = ProfileLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return {}, origins, problems
        data = _convert(loader, node, (), file, origins, problems)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        reason = getattr(exc, "problem", None) or str(exc)
        problems.append(Problem(file, "", f"not valid YAML: {reason}", line))
        return {}, origins, problems
    finally:
        loader.dispose()
    origins[()] = (file, node.start_mark.line + 1)
    return data, origins, problems


def _convert(
    loader: ProfileLoader,
    node: yaml.Node,
    path: KeyPath,
    file: str,
    origins: Origins,
    problems: list[Problem],
) -> Any:
    origins.setdefault(path, (file, node.start_mark.line + 1))
    if isinstance(node, yaml.MappingNode):
        loader.flatten_mapping(node)  # YAML merge keys (<<: *anchor)
        out: dict[str, Any] = {}
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node)
            line = key_node.start_mark.line + 1
            if not isinstance(key, str):
                problems.append(Problem(file, format_path(path), f"key {key!r} is not text", line))
                continue
            if key in out:
                problems.append(
                    Problem(file, format_path((*path, key)), "written twice in one mapping", line)
                )
                continue
            origins[(*path, key)] = (file, line)
            out[key] = _convert(loader, value_node, (*path, key), file, origins, problems)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [
            _convert(loader, item, (*path, i), file, origins, problems)
            for i, item in enumerate(node.value)
        ]
    return loader.construct_object(node)


def read_file(path: Path) -> tuple[Any, Origins, list[Problem]]:
    try:
        text = path.read_text()
    except OSError as exc:
        return {}, {}, [Problem(str(path), "", f"cannot read: {exc.strerror or exc}")]
    return read_yaml(text, str(path))
