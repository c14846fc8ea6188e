"""A synthetic frame producer for the grabber device: no rendering, exact line contents."""

from __future__ import annotations

import numpy as np

from drivers.video import source as v


class RowNumbers:
    """Frame ``n``'s line at frame row ``r`` carries ``(r + 3 n) % 256`` (top field = even
    rows); remembers the mid-exposure instants it was asked for."""

    def __init__(self) -> None:
        self.calls = 0
        self.instants: list[tuple[float, float]] = []

    def fields(self, frame: int, t_first: float, t_second: float,
               fmt: v.CaptureFormat) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        self.instants.append((t_first, t_second))
        rows = np.arange(576)[:, None]
        image = np.broadcast_to((rows + 3 * frame) % 256, (576, fmt.bytesperline))
        image = image.astype(np.uint8)
        return image[0::2], image[1::2]
