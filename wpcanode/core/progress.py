"""Progress of long jobs (collect, training) on stderr through tqdm: a bar redrawn in place on a
terminal, nothing where stderr is not one (logs, CI), so a job's output there stays its results."""

from __future__ import annotations

import sys

from tqdm import tqdm


class Progress:
    """``total`` steps of ``label`` counted in ``unit``; ``enabled=False`` draws nothing."""

    def __init__(self, total: int, label: str, unit: str = "", enabled: bool = True, stream=None):
        stream = stream or sys.stderr
        shown = enabled and hasattr(stream, "isatty") and stream.isatty()
        self.total, self.done = max(int(total), 1), 0
        self._bar = tqdm(total=self.total, desc=label, unit=f" {unit}" if unit else "it", file=stream,
                         disable=not shown, dynamic_ncols=True, leave=True)  # fmt: skip

    def update(self, n: int = 1) -> None:
        step = min(n, self.total - self.done)
        self.done += step
        self._bar.update(step)
        if self.done == self.total:
            self._bar.close()
