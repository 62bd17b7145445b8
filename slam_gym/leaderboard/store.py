"""The durable results file, ``results.jsonl``: a header line, then one checksummed JSON record per episode."""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np

from ..evaluation import canonical_json, is_int

__all__ = ["RESULTS_FILE", "ResultsFileError", "read_results", "ResultsAppender"]

RESULTS_FILE = "results.jsonl"
_HEADER_KEY = "slam_gym_results"
_FORMAT = 2  #: 2: every line carries a checksum; 1 (before): none
_CHECKSUM_KEY = "checksum"


class ResultsFileError(RuntimeError):
    """A results file that is not ours, or is damaged: refused, never overwritten."""


def _checksum(record: dict) -> str:
    """sha256 of the canonical JSON of ``record`` without its checksum field (hex).

    Parameters
    ----------
    record : a line's content as JSON reads it back (plain dicts, lists, str, numbers, None)
    """
    content = {k: v for k, v in record.items() if k != _CHECKSUM_KEY}
    return hashlib.sha256(canonical_json(content).encode()).hexdigest()


def _damaged(path: Path, n: int, what: str) -> ResultsFileError:
    return ResultsFileError(f"{path}: line {n} {what}; the file is damaged and was left untouched. Remove that line "
                            "(its episode is played again), move the file away, or choose another --out")


def _check_record(path: Path, n: int, record) -> None:
    """Refuse line ``n``, a record, that is not a JSON object or whose checksum is missing or does not match."""
    if not isinstance(record, dict):
        raise _damaged(path, n, "is not a results record (not a JSON object)")
    if _CHECKSUM_KEY not in record:
        raise _damaged(path, n, "has no checksum")
    if record[_CHECKSUM_KEY] != _checksum(record):
        raise _damaged(path, n, "does not match its checksum (it was edited or damaged)")


def read_results(path: Path) -> dict[str, dict]:
    """The records of a results file by task key, a key's newest record winning.

    Parameters
    ----------
    path : the ``results.jsonl`` file; absent: no records

    Returns
    -------
    dict of task key -> record (without its checksum)

    Raises
    ------
    ResultsFileError
        for a file that is not ours (no header), of another format, or damaged: an incomplete last line, a line that
        does not parse or is not a record, a checksum that is missing or does not match. The message names the file
        and the line; the file is never changed.
    """
    if not path.exists():
        return {}
    rows: dict[str, dict] = {}
    with path.open("rb") as fh:
        data = fh.read()
    if not data:
        raise ResultsFileError(f"{path} is empty: not a slam-gym results file; move it away or choose another --out")
    lines = data.split(b"\n")
    if lines[-1] == b"":
        lines.pop()
    else:
        raise ResultsFileError(f"{path}: the last line is incomplete (line {len(lines)}); the file is damaged. "
                               "It was left untouched; repair or remove it, or choose another --out")
    try:
        header = json.loads(lines[0])
    except (json.JSONDecodeError, UnicodeDecodeError):
        header = None
    version = header.get(_HEADER_KEY) if isinstance(header, dict) else None
    if not is_int(version):
        raise ResultsFileError(f"{path} is not a slam-gym results file (no header line); it was left untouched. "
                               "Choose another --out or move the file away")
    if version < _FORMAT:
        raise ResultsFileError(f"{path} is a results file of format {version}, written by an older slam-gym: this one "
                               f"reads format {_FORMAT} (a checksum on every record) and cannot resume it. It was left "
                               "untouched: move it away or choose another --out")
    if version > _FORMAT:
        raise ResultsFileError(f"{path} is a results file of format {version}, written by a newer slam-gym: this one "
                               f"reads format {_FORMAT}. It was left untouched: upgrade slam-gym, move it away or "
                               "choose another --out")
    if header.get(_CHECKSUM_KEY) != _checksum(header):
        raise ResultsFileError(f"{path}: line 1, the header, has no checksum or does not match it (it was edited or "
                               "damaged); the file was left untouched. Move it away or choose another --out")
    for n, line in enumerate(lines[1:], start=2):
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise _damaged(path, n, "is not a results record (not JSON)") from None
        _check_record(path, n, row)
        if not isinstance(row.get("key"), str):
            raise _damaged(path, n, "is not a results record (no task key)")
        del row[_CHECKSUM_KEY]
        rows[row["key"]] = row
    return rows


class ResultsAppender:
    """Appends one JSON line per record with a single write, flushed and fsynced (durable as it completes).

    Each line carries the checksum of its content as it reads back (its sha256); the caller's record is not
    changed.
    """

    def __init__(self, path: Path):
        new = not path.exists()
        self.fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if new:
            self.write({_HEADER_KEY: _FORMAT, "created": time.strftime("%Y-%m-%dT%H:%M:%S")})

    def write(self, record: dict) -> None:
        # the checksum is of what JSON reads back (numpy values become plain ones), the content a reader checks
        content = json.loads(json.dumps(record, default=_json_default, allow_nan=True))
        content[_CHECKSUM_KEY] = _checksum(content)
        line = (json.dumps(content, allow_nan=True) + "\n").encode()
        os.write(self.fd, line)
        os.fsync(self.fd)

    def close(self) -> None:
        os.close(self.fd)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.bool_,)):
        return bool(o)
    return str(o)
