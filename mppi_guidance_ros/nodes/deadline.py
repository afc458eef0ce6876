"""The deadline policy of ``mppi_controller`` (``deadline_policy: adapt``): the levels of work per control
step, shrunk after overruns and regrown with slack, and the K that would fit a budget. Pure logic, ROS-free."""

from __future__ import annotations

SOLVE_BUDGET = 0.6   # a solve may take this fraction of control_dt (the rest: transport, the executor)


class DeadlineAdapter:
    """``deadline_policy: adapt``: meet the solve budget by shrinking the work per control step.

    Levels, from the most work to the least: the configured iterations down to 1 at the full K,
    then K halved step by step down to ``min_samples`` (1 iteration). After a solve that took
    longer than ``budget`` the level drops by one; after a second overrun in a row it drops to
    the work that would fit (time taken as linear in K x iterations), so one spike of the
    machine's load costs one level, a device that is too slow a few solves; after
    ``grow_after`` solves in a row whose time, scaled to the next bigger level, would still fit
    in ``grow_margin`` x budget, it grows by one.

    Pure logic (no clocks): :meth:`observe` takes the measured solve time of the current level.
    """

    def __init__(self, samples: int, iterations: int, budget_s: float, min_samples: int,
                 grow_after: int = 10, grow_margin: float = 0.7):
        self.budget = float(budget_s)
        self.grow_after = int(grow_after)
        self.grow_margin = float(grow_margin)
        self.levels = self.make_levels(samples, iterations, min_samples)
        self.index = 0
        self.slack_run = 0
        self.over_run = 0
        self.shrinks = 0
        self.grows = 0

    @staticmethod
    def make_levels(samples: int, iterations: int, min_samples: int) -> list[tuple[int, int]]:
        """``[(K, iterations), ...]`` from the configured work down to the floor."""
        floor = max(1, min(int(min_samples), int(samples)))
        levels = [(int(samples), it) for it in range(int(iterations), 0, -1)]
        k = int(samples)
        while k // 2 >= floor:
            k //= 2
            levels.append((k, 1))
        if levels[-1][0] > floor:
            levels.append((floor, 1))
        return levels

    @property
    def level(self) -> tuple[int, int]:
        return self.levels[self.index]

    def work(self, index: int | None = None) -> float:
        k, it = self.levels[self.index if index is None else index]
        return float(k * it)

    def start_at(self, t_iter_full: float) -> None:
        """Start at the biggest level whose predicted time (``t_iter_full`` per iteration at the full K,
        linear in K x iterations) fits the budget."""
        full = self.work(0) / self.levels[0][1]  # K at 1 iteration
        for i in range(len(self.levels)):
            if t_iter_full * self.work(i) / full <= self.budget * self.grow_margin:
                self.index = i
                return
        self.index = len(self.levels) - 1

    def observe(self, solve_s: float) -> tuple[int, int] | None:
        """Record one solve at the current level; the new level if it changed, else ``None``."""
        if solve_s > self.budget:
            self.slack_run = 0
            self.over_run += 1
            if self.index == len(self.levels) - 1:
                return None
            i = self.index + 1
            if self.over_run >= 2:
                # The work that would fit: jump as many levels as the overrun needs (at least one).
                target = self.work() * self.budget * self.grow_margin / max(solve_s, 1e-12)
                while i < len(self.levels) - 1 and self.work(i) > target:
                    i += 1
            self.index = i
            self.shrinks += 1
            return self.level
        self.over_run = 0
        if self.index == 0:
            return None
        predicted = solve_s * self.work(self.index - 1) / self.work()
        if predicted <= self.budget * self.grow_margin:
            self.slack_run += 1
        else:
            self.slack_run = 0
        if self.slack_run >= self.grow_after:
            self.slack_run = 0
            self.index -= 1
            self.grows += 1
            return self.level
        return None


def fitting_samples(samples: int, t_iter: float, budget_s: float, floor: int = 64) -> int | None:
    """The largest power-of-two K <= ``samples`` whose predicted iteration time (linear in K from
    ``t_iter`` at ``samples``) fits ``budget_s``; ``None`` if not even ``floor`` does."""
    k = 1 << (int(samples).bit_length() - 1)
    if k > samples:
        k //= 2
    while k >= floor:
        if t_iter * k / samples <= budget_s:
            return k
        k //= 2
    return None
