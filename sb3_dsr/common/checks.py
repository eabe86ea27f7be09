"""Loss bookkeeping that costs one device transfer per ``train()`` call (one GPU synchronisation instead of one
``.item()`` per term and step), and the non-finite check."""

from __future__ import annotations

import math
from collections import defaultdict

import torch as th

__all__ = ["TrainStats"]


class TrainStats:
    """Per-step loss terms of one ``train()`` call, 0-d tensors on the device until :meth:`finalize`; ``algorithm``
    names the algorithm in its errors."""

    def __init__(self, algorithm: str) -> None:
        self.algorithm = algorithm
        self._entries: list[tuple[int, str, th.Tensor]] = []

    def add(self, step: int, **terms: th.Tensor | float) -> None:
        """Record scalar terms of gradient step ``step`` (tensors are detached, nothing is synchronised)."""
        for name, value in terms.items():
            tensor = value.detach() if isinstance(value, th.Tensor) else th.tensor(float(value))
            if tensor.numel() != 1:
                tensor = tensor.float().mean()
            self._entries.append((step, name, tensor.reshape(())))

    def finalize(self) -> dict[str, float]:
        """The mean of every term over the recorded steps (what ``train/<term>`` records), in one transfer; raises
        :class:`FloatingPointError` naming the first non-finite term and its gradient step."""
        if not self._entries:
            return {}
        devices = {tensor.device for _, _, tensor in self._entries}
        device = next(iter(devices)) if len(devices) == 1 else th.device("cpu")
        values = th.stack([tensor.to(device=device, dtype=th.float32) for _, _, tensor in self._entries]).tolist()
        sums: dict[str, float] = defaultdict(float)
        counts: dict[str, int] = defaultdict(int)
        first_bad: tuple[int, int] | None = None  # (step, entry index)
        for index, ((step, name, _), value) in enumerate(zip(self._entries, values, strict=True)):
            if not math.isfinite(value) and (first_bad is None or step < first_bad[0]):
                first_bad = (step, index)
            sums[name] += value
            counts[name] += 1
        if first_bad is not None:  # which term, which gradient step, and what to try
            step, index = first_bad
            raise FloatingPointError(
                f"{self.algorithm}: the loss term {self._entries[index][1]!r} is {values[index]} at gradient step "
                f"{step}. Lower the learning rate (or the term's weight), check the rewards and actions for NaN/inf, "
                "or try precision='fp32'."
            )
        self._entries.clear()
        return {name: sums[name] / counts[name] for name in sums}
