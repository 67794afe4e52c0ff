"""Suite rows on disk as they arrive: ``runs.jsonl``, one JSON object a line, flushed and fsynced per row, so
an interrupted suite (Ctrl-C, a lost node, a killed job) resumes with the runs it had.

The first line is a header with everything a row depends on besides its key (the config the runs used,
the parameters set over it, the scenario settings). Resuming into a directory whose header differs is
refused — mixing rows of two different experiments would be silent data loss of a different kind. A last
line cut short by the interruption is dropped (and cut off the file) and that run is done again. Runs that
raised go to ``failures.jsonl`` (with the traceback) and are retried on the next start.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from sim.experiments.executors import RunKey

RUNS = "runs.jsonl"
FAILURES = "failures.jsonl"


class StoreMismatch(RuntimeError):
    """The directory holds rows of another experiment (other config, parameters or scenario settings)."""


def _key(row: dict[str, Any]) -> RunKey:
    return (int(row["seed"]), str(row["method"]), str(row["policy"]))


_ABSENT = object()


def header_diff(stored: Any, now: Any, path: str = "") -> list[str]:
    """Where two headers differ, as ``dotted.path: stored → now`` (a key only one of them has shows as absent
    on the other side: a config key added since the runs were stored, say), so a refusal says what changed."""
    if isinstance(stored, dict) and isinstance(now, dict):
        out: list[str] = []
        for k in sorted(set(stored) | set(now), key=str):
            out += header_diff(stored.get(k, _ABSENT), now.get(k, _ABSENT), f"{path}.{k}" if path else str(k))
        return out
    if stored == now:
        return []

    def show(v: Any) -> str:
        return "absent" if v is _ABSENT else json.dumps(v)[:60]

    return [f"{path or '(header)'}: {show(stored)} → {show(now)}"]


class RunStore:
    def __init__(self, out_dir: Path, header: dict[str, Any], *, fresh: bool = False) -> None:
        self.dir = out_dir
        self.path = out_dir / RUNS
        self.header = json.loads(json.dumps(header))  # what it will read back as
        self.rows: dict[RunKey, dict[str, Any]] = {}
        out_dir.mkdir(parents=True, exist_ok=True)
        if fresh:
            for name in (RUNS, FAILURES):
                (out_dir / name).unlink(missing_ok=True)
        if self.path.exists() and self.path.stat().st_size > 0:
            self._load()
        else:
            with self.path.open("w", encoding="utf-8") as f:
                f.write(json.dumps({"header": self.header}, sort_keys=True) + "\n")
                f.flush()
                os.fsync(f.fileno())
        self._f = self.path.open("a", encoding="utf-8")

    def _load(self) -> None:
        good = 0  # byte offset after the last complete, parsable line
        with self.path.open("rb") as f:
            data = f.read()
        lines = data.split(b"\n")
        complete = lines[:-1]  # the part after the last newline is unfinished (or empty)
        for i, raw in enumerate(complete):
            try:
                obj = json.loads(raw)
            except json.JSONDecodeError:
                if i == len(complete) - 1:
                    break  # the interrupted write
                raise StoreMismatch(f"{self.path}: line {i + 1} is not JSON; not a suite run file?") from None
            if i == 0:
                if not isinstance(obj, dict) or "header" not in obj:
                    raise StoreMismatch(f"{self.path}: no header line; not a suite run file")
                if obj["header"] != self.header:
                    diff = header_diff(obj["header"], self.header)
                    shown = "; ".join(diff[:8]) + (f"; and {len(diff) - 8} more" if len(diff) > 8 else "")
                    raise StoreMismatch(f"{self.path} holds runs of other settings (stored → now: {shown}); "
                                        "use another --out directory, or --fresh to discard them")
            else:
                self.rows[_key(obj)] = obj
            good += len(raw) + 1
        if good == 0:
            raise StoreMismatch(f"{self.path}: no header line; not a suite run file")
        if good < len(data):
            with self.path.open("r+b") as f:
                f.truncate(good)

    def done(self) -> set[RunKey]:
        return set(self.rows)

    def add(self, row: dict[str, Any]) -> None:
        text = json.dumps(row, sort_keys=True)
        self._f.write(text + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())
        self.rows[_key(row)] = json.loads(text)  # the same row a resumed suite reads back

    def add_failure(self, key: RunKey, error: str) -> None:
        with (self.dir / FAILURES).open("a", encoding="utf-8") as f:
            f.write(json.dumps({"seed": key[0], "method": key[1], "policy": key[2], "error": error}) + "\n")

    def select(self, keys: Iterable[RunKey]) -> list[dict[str, Any]]:
        """The stored rows of ``keys`` (those that exist), ordered by key."""
        return [self.rows[k] for k in sorted(keys) if k in self.rows]

    def close(self) -> None:
        self._f.close()
