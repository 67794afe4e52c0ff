"""File and device depth sources: 16-bit PNG folders, .npy/.npz stacks, looping, clear refusals."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera.sources import DeviceSource, FileSource, SourceError


def test_png_folder_plays_in_name_order_and_loops(tmp_path: Path) -> None:
    for i in range(3):
        assert cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), np.full((6, 8), 1000 + i, dtype=np.uint16))
    frames = list(FileSource(tmp_path))
    assert [int(f[0, 0]) for f in frames] == [1000, 1001, 1002]
    assert frames[0].dtype == np.uint16
    src = iter(FileSource(tmp_path, loop=True))
    assert [int(next(src)[0, 0]) for _ in range(5)] == [1000, 1001, 1002, 1000, 1001]


def test_npy_and_npz_stacks(tmp_path: Path) -> None:
    stack = np.arange(2 * 6 * 8, dtype=np.uint16).reshape(2, 6, 8)
    np.save(tmp_path / "s.npy", stack)
    np.savez(tmp_path / "s.npz", depth=stack)
    for name in ("s.npy", "s.npz"):
        out = list(FileSource(tmp_path / name))
        assert len(out) == 2 and np.array_equal(out[1], stack[1])


def test_eight_bit_png_and_float_stack_are_refused(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((6, 8), dtype=np.uint8))
    with pytest.raises(SourceError, match="16-bit"):
        list(FileSource(tmp_path))
    np.save(tmp_path / "f.npy", np.zeros((1, 6, 8), dtype=np.float32))
    with pytest.raises(SourceError, match="16-bit"):
        list(FileSource(tmp_path / "f.npy"))
    with pytest.raises(SourceError):
        FileSource(tmp_path / "missing.npz")


def test_device_that_cannot_open_gives_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="OpenCV cannot open"):
        DeviceSource(str(tmp_path / "no-such-device.avi"))
