"""Results files that survive anything: one CSV row per finished episode, written atomically.

Long jobs (evaluations, sweeps) append a row the moment an episode ends. A kill at any moment
loses at most the episode in flight, and a file never mixes two experiments, two writers or
two versions of an input file:

* **one writer**: a :class:`ResultsFile` holds an advisory lock (``fcntl.flock`` on
  ``PATH.lock``, which names the holder's pid and host) from the moment it opens the file
  until :meth:`ResultsFile.close`; a second writer, in this process or another, is refused at
  once with the holder named, before it reads or writes anything;
* **whole rows**: every row is written by ``os.write`` calls of one whole line on a file opened
  in append mode (a short write is continued; a failed one is cut back off), then ``fsync``:
  a reader sees whole rows, and a crash can leave only a partial *last* line;
* **validated on open, byte for byte**: lines end in LF or CRLF (both are read, offsets are
  counted in bytes); a partial last line (no newline, bad UTF-8, or the wrong number of
  fields) is cut off and its episode runs again; a 0-byte file or a cut-off header is
  rewritten; a complete header with other columns, a damaged row before the last, or two
  rows of one key (with their line numbers) are refused;
* **one experiment**: each row carries the experiment it belongs to (a hash of everything
  that defines an episode except the row key: scenario, faults, environment settings) and the
  rows of one file must share it: resuming with another scenario or other faults is refused
  with the difference named. The row key (e.g. policy and seed) says which episodes are done;
* **inputs by content**: a row may record the content hashes of the files it was made from
  (model, scenario file) in an ``inputs`` column; :meth:`ResultsFile.check_inputs` refuses to
  continue rows whose files have changed since, naming the file.

:func:`write_atomic` writes whole files (sidecars, summaries, checkpoints) through a
temporary file, with ``fsync`` of the file and of its directory.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import hashlib
import io
import json
import math
import os
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "INPUTS",
    "ResultsFile",
    "ResultsFileError",
    "experiment_id",
    "file_digest",
    "write_atomic",
]

INPUTS = "inputs"  # the column of content hashes: JSON {role: digest} (see check_inputs)


class ResultsFileError(ValueError):
    """A results file that cannot be continued; the message names the file and the cause."""


def experiment_id(definition: dict[str, Any]) -> str:
    """A short stable hash (12 hex digits) of a JSON-serializable experiment definition."""
    text = json.dumps(definition, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def file_digest(path: str | Path, *, limit: int | None = None) -> str:
    """SHA-256 (16 hex digits) of a file's bytes, or of a directory's files and their names.

    Parameters
    ----------
    path
        A file, or a directory (every file below it, with its relative path, in sorted order).
    limit
        Refuse before hashing when the bytes to read exceed this many (a model directory that
        is really a virtual environment).

    Raises
    ------
    ValueError
        If ``path`` is neither a file nor a directory, or holds more than ``limit`` bytes.
    OSError
        If a file cannot be read.
    """
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.is_file())
    else:
        raise ValueError(f"no file or directory {str(path)!r}")
    if limit is not None:
        size = sum(f.stat().st_size for f in files)
        if size > limit:
            raise ValueError(
                f"{str(path)!r} holds {size / 2**20:.0f} MiB, more than the {limit / 2**20:.0f} "
                "MiB a model may have; is it the right path?"
            )
    digest = hashlib.sha256()
    for file in files:
        if file != path:
            digest.update(str(file.relative_to(path)).encode() + b"\0")
        with file.open("rb") as handle:
            for block in iter(lambda h=handle: h.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()[:16]


def _fsync_directory(directory: Path) -> None:
    with contextlib.suppress(OSError):  # some file systems cannot open a directory
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_all(fd: int, payload: bytes) -> None:
    """``os.write`` until every byte is written; a write that makes no progress is ENOSPC."""
    view = memoryview(payload)
    while view:
        written = os.write(fd, view)
        if written <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = view[written:]


def write_atomic(path: str | Path, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` through a temporary file.

    The temporary file is written whole and fsynced, renamed over ``path``, and the directory
    is fsynced: a kill or a power loss at any moment leaves the old file or the new one, never
    half of one.

    Raises
    ------
    OSError
        If the directory is not writable or the disk is full (the temporary file is removed
        and ``path`` is left as it was).
    """
    path = Path(path)
    payload = data.encode() if isinstance(data, str) else bytes(data)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(fd, payload)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_directory(path.parent)


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # lossless; nan and inf read back with float()
    return str(value)


class ResultsFile:
    """An append-only CSV of episode rows belonging to one experiment, with one writer.

    Use it as a context manager (or call :meth:`close`): the lock is held from construction
    until then.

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
        If another writer holds the file (named), its header names other columns, a row
        before the last is damaged, two rows share a key (line numbers named), or its rows
        belong to another experiment.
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
        self._lines: list[int] = []  # the line number of each row, for messages
        self._lock_fd: int | None = None
        self._lock()
        try:
            self._validate()
        except BaseException:
            self.close()
            raise

    # The writer's lock -------------------------------------------------------------------
    @property
    def lock_path(self) -> Path:
        """``PATH.lock``: the advisory lock file, naming its holder."""
        return self.path.with_name(self.path.name + ".lock")

    def _lock(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 400).decode(errors="replace").strip() or "another writer"
            os.close(fd)
            raise ResultsFileError(
                f"{self.path} is being written by {holder}; wait for that run to end or "
                "choose another file"
            ) from None
        except BaseException:
            os.close(fd)
            raise
        stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {stamp}\n".encode(), 0)
        self._lock_fd = fd

    def close(self) -> None:
        """Release the writer's lock (further appends are refused)."""
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._lock_fd, 0)
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    def __enter__(self) -> ResultsFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    # Reading and repair ------------------------------------------------------------------
    def _validate(self) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        header_text = ",".join(self.fields)
        if b"\n" not in data:
            # 0 bytes, or a header cut off before its newline: nothing was recorded yet
            if header_text.encode().startswith(data.rstrip(b"\r")):
                self._truncate(0)
                return
            raise ResultsFileError(
                f"{self.path}: unreadable header {data[:80]!r}; expected {header_text!r}"
            )
        # (start offset, end offset after the newline, text without the line ending)
        lines: list[tuple[int, int, str | None]] = []
        start = 0
        while (newline := data.find(b"\n", start)) != -1:
            raw = data[start:newline]
            raw = raw[:-1] if raw.endswith(b"\r") else raw
            try:
                text: str | None = raw.decode()
            except UnicodeDecodeError:
                text = None
            lines.append((start, newline + 1, text))
            start = newline + 1
        good_end = start  # bytes after the last newline are a partial row: cut off
        header = lines[0][2]
        if header is None or _csv_row(header) != self.fields:
            raise ResultsFileError(
                f"{self.path}: its columns {(header or '?')[:120]!r} are not this experiment's "
                f"{header_text[:120]!r}; choose another file"
            )
        parsed: list[dict[str, str]] = []
        numbers: list[int] = []
        for index, (begin, _, text) in enumerate(lines[1:], start=1):
            row = _csv_row(text) if text is not None else None
            if row is None or len(row) != len(self.fields):
                if index == len(lines) - 1:
                    good_end = begin  # a malformed last row: its write was cut
                    break
                got = "no CSV record (bad bytes)" if row is None else f"{len(row)} fields"
                raise ResultsFileError(
                    f"{self.path}: line {index + 1} has {got}, expected {len(self.fields)} "
                    "fields; the file is damaged before its last row"
                )
            parsed.append(dict(zip(self.fields, row, strict=True)))
            numbers.append(index + 1)
        others = {r["experiment"] for r in parsed} - {self.experiment_id}
        if others:
            raise ResultsFileError(
                f"{self.path}: holds rows of another experiment ({sorted(others)[0]}), "
                f"not {self.experiment_id}{self._difference()}; use another file"
            )
        first_line: dict[tuple[str, ...], int] = {}
        for row, number in zip(parsed, numbers, strict=True):
            key = tuple(row[k] for k in self.key)
            if key in first_line:
                raise ResultsFileError(
                    f"{self.path}: lines {first_line[key]} and {number} record the same "
                    f"episode {dict(zip(self.key, key, strict=True))}; a file holds each "
                    "episode once (remove one of them)"
                )
            first_line[key] = number
        if good_end != len(data):
            self._truncate(good_end)
        self.rows = parsed
        self._lines = numbers

    def _difference(self) -> str:
        """`` (scenario differs: ...)`` from the sidecar definition, when it is readable."""
        try:
            before = json.loads(self.sidecar_path.read_text())
        except (OSError, ValueError):
            return ""
        if not isinstance(before, dict):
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

    @property
    def sidecar_path(self) -> Path:
        """``PATH.json``: the experiment's definition, written with the header."""
        return self.path.with_suffix(self.path.suffix + ".json")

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
        return [{name: _parse(text) for name, text in row.items()} for row in self.rows]

    def check_inputs(
        self, expected_of: Callable[[dict[str, str]], dict[str, tuple[str, str]] | None]
    ) -> None:
        """Refuse to continue rows whose input files changed since they were recorded.

        Parameters
        ----------
        expected_of
            For a recorded row (text values), the inputs it would be made from now:
            ``{role: (file name, digest)}`` (e.g. ``{"model": ("runs/a/policy.pt", "3f…")}``),
            or None for a row this run does not continue (another policy's).

        Raises
        ------
        ResultsFileError
            Naming the line, the role, the file and both digests of the first row whose
            recorded inputs differ from the current ones.
        """
        if INPUTS not in self.fields:
            raise ValueError(f"{self.path}: this file has no {INPUTS!r} column")
        for row, number in zip(self.rows, self._lines, strict=True):
            expected = expected_of(row)
            if expected is None:
                continue
            try:
                recorded = json.loads(row[INPUTS]) if row[INPUTS] else {}
            except ValueError:
                recorded = None
            if not isinstance(recorded, dict):
                raise ResultsFileError(f"{self.path}: line {number}: unreadable {INPUTS} column")
            for role in sorted(set(expected) | set(recorded)):
                label, now = expected.get(role, ("(none)", None))
                if recorded.get(role) != now:
                    raise ResultsFileError(
                        f"{self.path}: line {number} "
                        f"({', '.join(f'{k}={row[k]}' for k in self.key)}) was made with "
                        f"another {role} file than {label} (content {recorded.get(role)} "
                        f"then, {now} now): the file changed since; remove those rows or "
                        "choose another file"
                    )

    # Writing -----------------------------------------------------------------------------
    def append(self, row: dict[str, Any]) -> None:
        """Write one row atomically (whole-line writes, then fsync).

        Raises
        ------
        ResultsFileError
            If a column is missing or holds a line break, the episode is already recorded,
            or the file was closed.
        OSError
            If the disk refuses the row; the file is cut back to its previous rows.
        """
        if self._lock_fd is None:
            raise ResultsFileError(f"{self.path}: closed; open it again to append")
        values = {"experiment": self.experiment_id, **row}
        missing = [f for f in self.fields if f not in values]
        if missing:
            raise ResultsFileError(f"{self.path}: row lacks column {missing[0]!r}")
        if self.has(values):
            raise ResultsFileError(
                f"{self.path}: episode {tuple(values[k] for k in self.key)} is already recorded"
            )
        line = [_format(values[f]) for f in self.fields]
        broken = [
            f for f, text in zip(self.fields, line, strict=True) if "\n" in text or "\r" in text
        ]
        if broken:
            raise ResultsFileError(f"{self.path}: column {broken[0]!r} holds a line break")
        payload = b""
        if not self.path.exists() or self.path.stat().st_size == 0:
            payload = (",".join(self.fields) + "\n").encode()
            write_atomic(
                self.sidecar_path,
                json.dumps(self.experiment, indent=2, sort_keys=True, default=str),
            )
        buffer = io.StringIO()
        csv.writer(buffer, lineterminator="\n").writerow(line)
        payload += buffer.getvalue().encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            before = os.fstat(fd).st_size
            try:
                _write_all(fd, payload)
                os.fsync(fd)
            except OSError as exc:
                with contextlib.suppress(OSError):
                    os.ftruncate(fd, before)
                raise OSError(
                    exc.errno, f"{self.path}: the row was not recorded ({exc.strerror})"
                ) from None
        finally:
            os.close(fd)
        self.rows.append(dict(zip(self.fields, line, strict=True)))
        self._lines.append(len(self.rows) + 1)

    def extend(self, rows: Iterable[dict[str, Any]]) -> None:
        """Append several rows, each atomically."""
        for row in rows:
            self.append(row)


def _csv_row(line: str) -> list[str] | None:
    """The fields of one line, or None where it is not a CSV record (a stray CR, say)."""
    try:
        return next(csv.reader([line]), [])
    except csv.Error:
        return None


def _parse(text: str) -> Any:
    try:
        number = float(text)
    except ValueError:
        return text
    if math.isfinite(number) and number == int(number) and text.lstrip("-").isdigit():
        return int(number)
    return number
