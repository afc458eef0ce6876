"""Message types by name: ``pkg/msg/Type`` of an rclpy class and back, and the ``ros2msg`` schema text
of a type (its ``.msg`` file with every dependency, as rosbag2 writes it)."""

from __future__ import annotations

import importlib
import os
import sys

from .errors import RecordingError

_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80


def type_name(msg_class) -> str:
    """``pkg/msg/Type`` of a generated rclpy message class."""
    pkg = msg_class.__module__.split(".")[0]
    return f"{pkg}/msg/{msg_class.__name__}"


def message_class(name: str):
    """The rclpy message class of ``pkg/msg/Type`` (or ``pkg/Type``)."""
    parts = name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg":
        raise RecordingError(f"message type {name!r} is not of the form pkg/msg/Type")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as exc:
        raise RecordingError(f"message type {name!r} is not installed ({exc})") from None


def _msg_file(pkg: str, name: str) -> str:
    """The ``.msg`` file of ``pkg/Name``: first the ament prefixes, then the share folder next
    to the Python package (PyPI wheels and apt both install ``<prefix>/share/<pkg>/msg``)."""
    rel = os.path.join("share", pkg, "msg", name + ".msg")
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    try:
        d = os.path.dirname(os.path.abspath(importlib.import_module(pkg).__file__))
        for _ in range(6):
            d = os.path.dirname(d)
            prefixes.append(d)
    except ImportError:
        pass
    prefixes.append(sys.prefix)
    for prefix in prefixes:
        path = os.path.join(prefix, rel)
        if os.path.isfile(path):
            return path
    raise RecordingError(f"no message definition for {pkg}/{name} (looked for {rel} in {prefixes})")


def _dependencies(pkg: str, text: str) -> list[str]:
    """Complex field types (``pkg/Type``) of a ``.msg`` text, in order of appearance."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]
        base = ftype.split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        elif "/" not in base:
            base = f"{pkg}/{base}"
        out.append(base)
    return out


def message_definition(name: str) -> str:
    """The ``ros2msg`` schema text of ``pkg/msg/Type``: its ``.msg`` text, then each dependency
    (depth first, once) after a line of 80 ``=`` and ``MSG: pkg/Type`` (the format rosbag2 writes)."""
    parts = name.split("/")
    pkg, base = parts[0], parts[-1]
    main = open(_msg_file(pkg, base), encoding="utf-8").read()
    seen, blocks = set(), []

    def visit(p, text):
        for dep in _dependencies(p, text):
            if dep in seen:
                continue
            seen.add(dep)
            dp, dn = dep.split("/")
            dtext = open(_msg_file(dp, dn), encoding="utf-8").read()
            blocks.append(f"{_SEPARATOR}\nMSG: {dep}\n{dtext}")
            visit(dp, dtext)

    visit(pkg, main)
    return "\n".join([main] + blocks)
