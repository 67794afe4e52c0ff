"""What the demo's monitor wrote: one JSON document a line, read back tolerantly, and fields as arrays.

A line that does not parse (the monitor was stopped mid-write) is skipped, never fatal: the report is
built from whatever was recorded.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

import numpy as np


def load_jsonl(path: Path) -> list[dict[str, Any]]:
    docs = []
    with contextlib.suppress(OSError), open(path, encoding="utf-8") as f:
        for line in f:
            with contextlib.suppress(ValueError):
                docs.append(json.loads(line))
    return docs


def series(docs: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([[np.nan if x is None else x for x in d[key]] if isinstance(d[key], list) else
                     (np.nan if d[key] is None else d[key]) for d in docs], dtype=float)
