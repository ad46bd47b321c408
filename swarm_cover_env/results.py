"""Results files that survive anything: one CSV row per finished episode, written atomically.

Long jobs (evaluations, sweeps) append a row the moment an episode ends. A kill at any moment
loses at most the episode in flight and never mixes two experiments:

* every row is one ``os.write`` of a whole line on a file opened in append mode, followed by
  ``fsync``: a reader sees whole rows, and a crash can leave only a partial *last* line;
* opening an existing file validates it: a partial last line (no newline, or the wrong number
  of fields) is cut off and its episode runs again; a 0-byte file or a cut-off header is
  rewritten; a complete header with other columns is refused;
* each row carries the experiment it belongs to (a hash of everything that defines an episode
  except the row key: scenario, faults, environment settings) and the rows of one file must
  share it: resuming with another scenario or other faults is refused with the difference
  named. The row key (e.g. policy and seed) says which episodes are done.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["ResultsFile", "ResultsFileError", "experiment_id"]


class ResultsFileError(ValueError):
    """A results file that cannot be continued; the message names the file and the cause."""


def experiment_id(definition: dict[str, Any]) -> str:
    """A short stable hash (12 hex digits) of a JSON-serializable experiment definition."""
    text = json.dumps(definition, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # lossless; nan and inf read back with float()
    return str(value)


class ResultsFile:
    """An append-only CSV of episode rows belonging to one experiment.

    Parameters
    ----------
    path
        The CSV file; created with its header on the first row.
    fields
        Columns after the fixed ``experiment`` column, in order.
    key
        Columns that identify an episode within the experiment (e.g. ``("policy", "seed")``).
    experiment
        The definition shared by every row (scenario, faults, settings); its hash is the
        ``experiment`` column, and its entries are kept next to the file as ``PATH.json``.

    Raises
    ------
    ResultsFileError
        If the file's header names other columns, or its rows belong to another experiment.
    OSError
        If the file cannot be read or written.
    """

    def __init__(
        self,
        path: str | Path,
        fields: Sequence[str],
        key: Sequence[str],
        experiment: dict[str, Any],
    ) -> None:
        self.path = Path(path)
        self.fields = ["experiment", *fields]
        self.key = tuple(key)
        missing = [k for k in self.key if k not in self.fields]
        if missing:
            raise ValueError(f"key column {missing[0]!r} is not among the fields")
        self.experiment = dict(experiment)
        self.experiment_id = experiment_id(self.experiment)
        self.rows: list[dict[str, str]] = []
        self._validate()

    # Reading and repair ------------------------------------------------------------------
    def _validate(self) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        header_text = ",".join(self.fields)
        if b"\n" not in data:
            # 0 bytes, or a header cut off before its newline: nothing was recorded yet
            if header_text.encode().startswith(data):
                self._truncate(0)
                return
            raise ResultsFileError(
                f"{self.path}: unreadable header {data[:80]!r}; expected {header_text!r}"
            )
        end = data.rfind(b"\n") + 1
        complete, tail = data[:end].decode(), data[end:]
        lines = complete.splitlines()
        if next(csv.reader([lines[0]])) != self.fields:
            raise ResultsFileError(
                f"{self.path}: its columns {lines[0][:120]!r} are not this experiment's "
                f"{header_text[:120]!r}; choose another file"
            )
        rows = list(csv.reader(io.StringIO("\n".join(lines[1:]) + "\n"))) if lines[1:] else []
        good_end = end
        if rows and len(rows[-1]) != len(self.fields):
            good_end = len("\n".join(lines[:-1]).encode()) + 1  # drop a malformed last row
            rows = rows[:-1]
        for number, row in enumerate(rows, start=2):
            if len(row) != len(self.fields):
                raise ResultsFileError(
                    f"{self.path}: line {number} has {len(row)} fields, expected "
                    f"{len(self.fields)}; the file is damaged beyond its last row"
                )
        parsed = [dict(zip(self.fields, row, strict=True)) for row in rows]
        others = {r["experiment"] for r in parsed} - {self.experiment_id}
        if others:
            raise ResultsFileError(
                f"{self.path}: holds rows of another experiment ({sorted(others)[0]}), "
                f"not {self.experiment_id}{self._difference()}; use another file"
            )
        if tail or good_end != end:
            self._truncate(good_end)
        self.rows = parsed

    def _difference(self) -> str:
        """`` (scenario differs: ...)`` from the sidecar definition, when it is readable."""
        sidecar = self.path.with_suffix(self.path.suffix + ".json")
        try:
            before = json.loads(sidecar.read_text())
        except (OSError, ValueError):
            return ""
        changed = [
            k
            for k in sorted(set(before) | set(self.experiment))
            if json.dumps(before.get(k), default=str, sort_keys=True)
            != json.dumps(self.experiment.get(k), default=str, sort_keys=True)
        ]
        if not changed:
            return ""
        k = changed[0]
        return f" ({k}: file has {before.get(k)!r}, now {self.experiment.get(k)!r})"

    def _truncate(self, size: int) -> None:
        with self.path.open("r+b") as handle:
            handle.truncate(size)
            handle.flush()
            os.fsync(handle.fileno())

    # Queries -----------------------------------------------------------------------------
    def done(self) -> set[tuple[str, ...]]:
        """Keys of the episodes already recorded."""
        return {tuple(row[k] for k in self.key) for row in self.rows}

    def has(self, row: dict[str, Any]) -> bool:
        """Whether an episode with this row's key is recorded."""
        return tuple(_format(row[k]) for k in self.key) in self.done()

    def records(self) -> list[dict[str, Any]]:
        """The recorded rows with numbers parsed (floats; ints where whole and in the key)."""
        out = []
        for row in self.rows:
            parsed: dict[str, Any] = {}
            for name, text in row.items():
                parsed[name] = _parse(text)
            out.append(parsed)
        return out

    # Writing -----------------------------------------------------------------------------
    def append(self, row: dict[str, Any]) -> None:
        """Write one row atomically (one write call, then fsync).

        Raises
        ------
        ResultsFileError
            If a key column is missing or the episode is already recorded.
        """
        values = {"experiment": self.experiment_id, **row}
        missing = [f for f in self.fields if f not in values]
        if missing:
            raise ResultsFileError(f"{self.path}: row lacks column {missing[0]!r}")
        if self.has(values):
            raise ResultsFileError(
                f"{self.path}: episode {tuple(values[k] for k in self.key)} is already recorded"
            )
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        if not self.path.exists() or self.path.stat().st_size == 0:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            writer.writerow(self.fields)
            sidecar = self.path.with_suffix(self.path.suffix + ".json")
            sidecar.write_text(json.dumps(self.experiment, indent=2, sort_keys=True, default=str))
        line = [_format(values[f]) for f in self.fields]
        writer.writerow(line)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, buffer.getvalue().encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        self.rows.append(dict(zip(self.fields, line, strict=True)))

    def extend(self, rows: Iterable[dict[str, Any]]) -> None:
        """Append several rows, each atomically."""
        for row in rows:
            self.append(row)


def _parse(text: str) -> Any:
    try:
        number = float(text)
    except ValueError:
        return text
    if math.isfinite(number) and number == int(number) and text.lstrip("-").isdigit():
        return int(number)
    return number
