"""Progress reporting for long work: a rich bar on a terminal, plain log lines elsewhere."""

from __future__ import annotations

import contextlib
import sys
import time

__all__ = ["progress_reporter"]


@contextlib.contextmanager
def progress_reporter(description: str, *, stream=None):
    """Yield ``update(done, total)``; draws a bar on a TTY, else prints every ~10 %.

    Args:
        description: what is being done ("pooling voxels").
        stream: where to write (default stderr, so --json output on stdout stays clean).
    """
    stream = stream or sys.stderr
    if stream.isatty():
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>5.1f} %"),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=Console(file=stream),
                      transient=True) as bar:
            task = bar.add_task(description, total=None)

            def update(done: int, total: int) -> None:
                bar.update(task, completed=done, total=total)

            yield update
        return
    state = {"last": -1.0, "t0": time.perf_counter()}

    def update(done: int, total: int) -> None:
        frac = done / total if total else 1.0
        if frac - state["last"] >= 0.1 or done == total:
            state["last"] = frac
            print(f"[bonesph] {description}: {100 * frac:5.1f} % ({time.perf_counter() - state['t0']:.1f} s)",
                  file=stream, flush=True)

    yield update
