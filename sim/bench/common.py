"""Shared plumbing of the benchmark commands: results folder, progress, tables, JSON."""
from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np


def results_dir(name: str | None = None) -> Path:
    """results/ (or $RINGROTOR_RESULTS_DIR), created on demand."""
    root = Path(os.environ.get("RINGROTOR_RESULTS_DIR", "results"))
    path = root / name if name else root
    path.mkdir(parents=True, exist_ok=True)
    return path


def distribution(values_ms: Iterable[float]) -> dict:
    v = np.asarray(list(values_ms), dtype=float)
    if v.size == 0:
        return {"median": None, "p90": None, "p99": None, "max": None, "n": 0}
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "p99": float(np.percentile(v, 99)), "max": float(v.max()), "n": int(v.size)}


def write_json(path: Path, data) -> Path:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)
    return path


def print_table(headers: Sequence[str], rows: Sequence[Sequence], title: str | None = None,
                file=None) -> None:
    """A plain aligned table (stays readable in logs and CI output)."""
    file = file or sys.stdout
    cells = [[str(h) for h in headers]] + [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    if title:
        print(title, file=file)
    for k, r in enumerate(cells):
        print("  ".join(c.rjust(w) if k else c.ljust(w) for c, w in zip(r, widths)), file=file)
        if k == 0:
            print("  ".join("-" * w for w in widths), file=file)


def _fmt(c) -> str:
    if isinstance(c, float):
        return f"{c:.4f}" if abs(c) < 100 else f"{c:.1f}"
    return "-" if c is None else str(c)


@contextmanager
def progress(description: str, total: float = 1.0, enabled: bool = True):
    """Progress bar on stderr (rich); yields update(fraction_done, text=None)."""
    if not enabled:
        yield lambda *_a, **_k: None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from rich.console import Console

    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), console=Console(stderr=True), transient=False) as bar:
        task = bar.add_task(description, total=total)

        def update(done: float, text: str | None = None):
            bar.update(task, completed=min(done, total), description=text or description)

        yield update
        bar.update(task, completed=total)
