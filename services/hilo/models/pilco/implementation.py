"""Which implementation PILCO's blocks run, in one place (moment matching, expected cost).

- The default: hand-written gradients (one autograd node per block and step) whose arithmetic runs
  in numpy on the CPU, where a 2 x 2 op costs ~1 us against ~5-10 us in torch, and in torch on CUDA.
- `autograd_implementation()`: the CPU takes the path CUDA takes (torch inside the blocks, autograd
  through the GP moments): the baseline `hilo bench pilco` times the numpy path against.
- `reference_implementation()`: the direct autograd implementations (GP moments over all E x E
  pairs, nothing cached, no hand-written backward): the bench's "before".

The blocks ask `reference()` and `numpy_backend(t)`, and move their arrays with `to_backend` /
`from_backend`."""

from __future__ import annotations

import contextlib

import numpy as np
import torch

_reference = False
_numpy = True


def reference() -> bool:
    """Whether the direct autograd implementations are selected."""
    return _reference


def numpy_backend(t: torch.Tensor) -> bool:
    """Whether a block run on `t` does its arithmetic in numpy: on the CPU, unless switched off or
    inside torch.compile."""
    return _numpy and t.device.type == "cpu" and not torch.compiler.is_compiling()


def to_backend(ts, use_np: bool) -> list:
    """Detached tensors, as numpy arrays when `use_np` (they share memory)."""
    return [t.detach().numpy() if use_np else t.detach() for t in ts]


def from_backend(xs, use_np: bool) -> tuple:
    """Back to tensors: numpy results wrapped without a copy, tensors as they are."""
    return tuple(torch.from_numpy(np.asarray(x)) if use_np else x for x in xs)


@contextlib.contextmanager
def reference_implementation():
    """Route the blocks through their direct autograd implementations (see the module docstring)."""
    global _reference
    old, _reference = _reference, True
    try:
        yield
    finally:
        _reference = old


@contextlib.contextmanager
def autograd_implementation():
    """Route the CPU through the autograd path that CUDA takes (see the module docstring)."""
    global _numpy
    old, _numpy = _numpy, False
    try:
        yield
    finally:
        _numpy = old
