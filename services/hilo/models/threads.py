"""torch's CPU thread count, set in the thread that runs the model.

`torch.set_num_threads` reaches only the OS thread that calls it (OpenMP keeps the count per thread):
a service that sets it at start and then runs its model in a Zenoh callback thread runs it with one
OpenMP thread per core. On this 2-core machine with the other services busy, that made a HuMIM
forecast take 7.6 ms at p50 and 1.9 s at p99 instead of 1.5 / 22 ms (measured 2026-12-13), and
`hilo intention` fell seconds behind the scans. Call `use_torch_threads` at the top of every
callback that runs torch: it sets the count once per thread."""

from __future__ import annotations

import threading

import torch

_local = threading.local()


def use_torch_threads(n: int) -> None:
    if n > 0 and getattr(_local, "n", None) != n:
        torch.set_num_threads(n)
        _local.n = n
