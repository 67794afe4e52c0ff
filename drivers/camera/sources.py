"""Where depth frames come from: a recording on disk or an OpenCV capture device.

Each source yields uint16 (H, W) count images; the driver stamps and publishes them. (The simulated
scene is a third source, in ``sim/``, because it needs the arm model.)
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

Counts = NDArray[np.uint16]


class SourceError(RuntimeError):
    """The source cannot deliver 16-bit depth; the message says why and what to do."""


def _as_counts(a: NDArray[np.generic], where: str) -> Counts:
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim != 2:
        raise SourceError(f"{where}: a depth image must be 2-D (H, W), got shape {a.shape}")
    if a.dtype == np.uint16:
        return a.astype(np.uint16, copy=False)
    if np.issubdtype(a.dtype, np.integer) and a.size and (a.min() < 0 or a.max() > 65535):
        raise SourceError(f"{where}: integer depth outside 0..65535")
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(np.uint16)
    raise SourceError(f"{where}: dtype {a.dtype} is not 16-bit depth counts (save uint16; 0 = invalid)")


class FileSource:
    """A folder of 16-bit PNGs (sorted by name), or a .npy (N, H, W) / .npz (first array) stack."""

    def __init__(self, path: str | Path, loop: bool = False) -> None:
        self.path = Path(path).expanduser()
        self.loop = loop
        if self.path.is_dir():
            self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() == ".png")
            if not self.files:
                raise SourceError(f"{self.path}: no .png files")
            self.stack: NDArray[np.generic] | None = None
        elif self.path.suffix in (".npy", ".npz"):
            if not self.path.exists():
                raise SourceError(f"{self.path}: no such file")
            data = np.load(self.path, allow_pickle=False)
            arr = data if isinstance(data, np.ndarray) else data[data.files[0]]
            if arr.ndim == 2:
                arr = arr[None]
            if arr.ndim != 3:
                raise SourceError(f"{self.path}: expected an (N, H, W) stack, got shape {arr.shape}")
            self.stack = arr
            self.files = []
        else:
            raise SourceError(f"{self.path}: not a folder of PNGs nor a .npy/.npz file")

    def __len__(self) -> int:
        return len(self.files) if self.stack is None else int(self.stack.shape[0])

    def _frame(self, i: int) -> Counts:
        if self.stack is not None:
            return _as_counts(np.asarray(self.stack[i]), f"{self.path}[{i}]")
        import cv2

        img = cv2.imread(str(self.files[i]), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise SourceError(f"{self.files[i]}: unreadable image")
        if img.dtype != np.uint16:
            raise SourceError(f"{self.files[i]}: {img.dtype} PNG; depth must be a 16-bit single-channel PNG")
        return _as_counts(img, str(self.files[i]))

    def __iter__(self) -> Iterator[Counts]:
        while True:
            for i in range(len(self)):
                yield self._frame(i)
            if not self.loop:
                return


class DeviceSource:
    """An OpenCV capture delivering 16-bit depth (e.g. ``device:0`` or an OpenNI2/RealSense backend spec).

    SPEC is an index or a path/URL; ``openni2:N`` selects the OpenNI2 backend's depth map. The first frame
    is checked: a capture that delivers 8-bit colour instead of 16-bit depth is refused with an explanation.
    """

    def __init__(self, spec: str) -> None:
        import cv2

        self.spec = spec
        if spec.startswith("openni2:"):
            self.cap = cv2.VideoCapture(int(spec.split(":", 1)[1] or 0), cv2.CAP_OPENNI2)
            self.retrieve_flag: int | None = getattr(cv2, "CAP_OPENNI_DEPTH_MAP", 0)
        else:
            self.cap = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
            self.retrieve_flag = None
            # ask for raw (unconverted) frames: depth devices then hand out 16-bit data
            self.cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        if not self.cap.isOpened():
            raise SourceError(f"device {spec!r}: OpenCV cannot open it (backend missing from this OpenCV build, "
                              f"or no such device); OpenCV build: {self._backends()}")

    @staticmethod
    def _backends() -> str:
        import cv2

        try:
            return ", ".join(cv2.videoio_registry.getBackendName(b) for b in cv2.videoio_registry.getBackends())
        except Exception:  # pragma: no cover - very old OpenCV
            return "unknown"

    def read(self) -> Counts:
        if self.retrieve_flag is not None:
            ok = self.cap.grab()
            ok, img = self.cap.retrieve(None, self.retrieve_flag) if ok else (False, None)
        else:
            ok, img = self.cap.read()
        if not ok or img is None:
            raise SourceError(f"device {self.spec!r}: no frame")
        if img.dtype != np.uint16:
            raise SourceError(f"device {self.spec!r} delivers {img.dtype} images with shape {img.shape}, not 16-bit "
                              "depth: this OpenCV build or backend cannot read depth from it (use an OpenCV build "
                              "with OpenNI2/RealSense support, or record to PNG and use file:PATH)")
        return _as_counts(img, f"device {self.spec!r}")

    def __iter__(self) -> Iterator[Counts]:
        while True:
            yield self.read()

    def close(self) -> None:
        self.cap.release()
