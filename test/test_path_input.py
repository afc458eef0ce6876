"""The path input's log (nodes/path_input.py): one INFO line per accepted path, at most one per
``PATH_LOG_INTERVAL`` in a path flood, the next line counting the paths accepted meanwhile."""

from __future__ import annotations

from mppi_guidance_ros.core.path import Path
from mppi_guidance_ros.nodes import path_input
from mppi_guidance_ros.nodes.path_input import PATH_LOG_INTERVAL, PathInput


class _Logger:
    def __init__(self):
        self.lines = []

    def info(self, msg):
        self.lines.append(msg)


class _Node:
    """What PathInput uses of a node."""

    def __init__(self):
        self.logger = _Logger()

    def create_subscription(self, *args, **kwargs):
        return object()

    def get_logger(self):
        return self.logger


def _more(line: str) -> int:
    """N of a line's "(N more accepted since the last line)", else 0."""
    return int(line.split("(")[-1].split(" more")[0]) if "more accepted" in line else 0


def test_a_path_flood_logs_one_line_per_interval_and_counts_the_rest(monkeypatch):
    clock = [1000.0]
    monkeypatch.setattr(path_input.time, "monotonic", lambda: clock[0])
    node = _Node()
    current = [None]

    def take(msg):
        current[0] = Path([[0.0, 0.0], [float(msg[0] + 250 * msg[1]), 0.0]])

    pi = PathInput(node, "path", take, lambda: current[0], raw=True)
    for k in range(400):  # a new path every 50 ms for 20 s
        pi._on_msg(bytes([k % 250 + 1, k // 250]))
        clock[0] += 0.05
    lines = list(node.logger.lines)
    assert pi.accepted_count == 400
    assert 19 <= len(lines) <= 21, len(lines)
    assert "more accepted since the last line" in lines[1]
    # every path is logged or counted in a later line, but for those after the last line
    counted = len(lines) + sum(_more(ln) for ln in lines)
    assert 400 - int(PATH_LOG_INTERVAL / 0.05) <= counted <= 400
    # the next path after a quiet interval is logged at once, counting the flood's unlogged tail
    clock[0] += 2 * PATH_LOG_INTERVAL
    pi._on_msg(bytes([7, 0]))
    assert len(node.logger.lines) == len(lines) + 1
    assert counted + _more(node.logger.lines[-1]) + 1 == 401


def test_every_path_of_a_slow_stream_is_logged(monkeypatch):
    node = _Node()
    current = [None]
    pi = PathInput(node, "path", lambda m: current.__setitem__(0, Path([[0.0, 0.0], [float(m[0]), 1.0]])),
                   lambda: current[0], raw=True)
    clock = [0.0]
    monkeypatch.setattr(path_input.time, "monotonic", lambda: clock[0])
    for k in range(5):
        pi._on_msg(bytes([k + 1]))
        clock[0] += PATH_LOG_INTERVAL + 0.01
    assert len(node.logger.lines) == 5 and all("more accepted" not in ln for ln in node.logger.lines)
