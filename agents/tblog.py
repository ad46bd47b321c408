"""TensorBoard event files beside the trainers' own logs, kept consistent with them on resume.

The trainers' logs of record are ``progress.csv`` (MAPPO/IPPO, :mod:`agents.mappo`) and
``progress.jsonl`` (RLlib, :mod:`agents.rllib_ppo`), rewritten atomically. With
``logger = "tensorboard"`` every row is also written as TensorBoard scalars (``tag`` = the
column, ``step`` = the iteration) into ``RUN_DIR/tensorboard``. Event files are append-only, so
a resumed run, which repeats the iterations after its last checkpoint, would show them twice;
:class:`TensorBoardLog` therefore starts the directory afresh from the rows the trainer kept
and appends from there. View it with ``tensorboard --logdir RUN_DIR/tensorboard``.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["LOGGERS", "TB_DIR", "TensorBoardLog", "check_logger"]

LOGGERS = ("csv", "tensorboard")  # csv: the trainer's own log only; tensorboard: both
TB_DIR = "tensorboard"


def check_logger(logger: str) -> None:
    """Refuse an unknown logger name (ValueError naming the choices)."""
    if logger not in LOGGERS:
        raise ValueError(f"logger must be one of {', '.join(LOGGERS)}, got {logger!r}")


class TensorBoardLog:
    """Scalars of every log row in ``run_dir/tensorboard``, replayed from ``rows`` first.

    Parameters
    ----------
    run_dir
        The run directory; its ``tensorboard`` subdirectory is this logger's alone (removed
        and rewritten when opened).
    rows
        The rows the trainer kept (a resumed run: those up to its checkpoint).
    step_key
        The column that is the step (``"iteration"``).

    Raises
    ------
    ImportError
        If the ``tensorboard`` package is not installed (``pip install tensorboard``).
    """

    def __init__(
        self, run_dir: Path, rows: Iterable[Mapping[str, Any]], step_key: str = "iteration"
    ) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:  # torch present, the tensorboard package missing
            raise ImportError(
                f"logger 'tensorboard' needs the tensorboard package: pip install tensorboard "
                f"({exc})"
            ) from None
        self.path = Path(run_dir) / TB_DIR
        shutil.rmtree(self.path, ignore_errors=True)
        self.step_key = step_key
        self._writer = SummaryWriter(log_dir=str(self.path))
        for row in rows:
            self.add(row)
        self._writer.flush()

    def add(self, row: Mapping[str, Any]) -> None:
        """Write one row's numeric columns as scalars at its step (flushed at once)."""
        step = int(row[self.step_key])
        for key, value in row.items():
            if key == self.step_key:
                continue
            number = _number(value)
            if number is not None:
                self._writer.add_scalar(key, number, global_step=step)
        self._writer.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        self._writer.close()


def _number(value: Any) -> float | None:
    """A finite float of a log value (CSV rows carry strings), or None for text and NaN."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None
