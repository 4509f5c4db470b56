"""Array-namespace layer: one piece of task code for numpy arrays and torch tensors.

The CPU physics back end hands the task code numpy views of C MuJoCo's state; the MuJoCo Warp back end
will hand it torch tensors that view the device arrays (``wp.to_torch``), and nothing may go through host
memory per step. Functions written against the array API standard run on both: they ask `namespace` for
the module that works on their inputs and call only standard functions on it::

    xp = namespace(q, v)
    return xp.stack([xp.cos(q[..., 0]), ...], axis=-1)

`namespace` gives numpy itself for numpy arrays and Python data (numpy >= 2 implements the standard in its
main namespace, so the numpy path calls the very functions it called before) and `array_api_compat.torch`
for torch tensors (results stay torch tensors on the inputs' device). Mixing numpy arrays with torch
tensors in one call is an error: the conversion would be a hidden host <-> device copy; `asarray_like`
makes it explicit where it belongs (setup, reset).

Beyond the standard the task code needs only `float_array` (its dtype rule differs per namespace, see
there) and `asarray_like`. Index assignment (``x[ids] = v``), slicing and the arithmetic operators work on
both kinds of array as they are.
"""

from __future__ import annotations

import sys

import numpy as np

_torch_namespace = None


def _torch_xp():
    global _torch_namespace
    if _torch_namespace is None:
        from array_api_compat import torch as compat_torch

        _torch_namespace = compat_torch
    return _torch_namespace


def namespace(*arrays):
    """The array namespace for `arrays`: `numpy` unless one of them is a torch tensor, then
    `array_api_compat.torch`. Python scalars may accompany tensors; numpy arrays may not (TypeError)."""
    torch = sys.modules.get("torch")
    if torch is None:  # no tensor can exist before torch is imported
        return np
    tensor = host = False
    for a in arrays:
        if type(a) is np.ndarray:  # the CPU path's case first: an exact type test is the cheapest
            host = True
        elif isinstance(a, torch.Tensor):
            tensor = True
        elif isinstance(a, np.ndarray):
            host = True
    if not tensor:
        return np
    if host:
        raise TypeError("arguments mix torch tensors and numpy arrays; convert one side explicitly "
                        "(vtdexmanip.xp.asarray_like) so that no host <-> device copy is hidden")
    return _torch_xp()


def float_array(x, xp):
    """`x` as a floating array of namespace `xp`.

    numpy: ``np.asarray(x, dtype=np.float64)``, the CPU path's rule (no copy when it is float64 already).
    torch: a floating tensor keeps its dtype (MuJoCo Warp's state is float32; a float64 copy of every
    state read would double the memory traffic on the GPU), other dtypes become float64 as on numpy.
    """
    if xp is np:
        return np.asarray(x, dtype=np.float64)
    if xp.isdtype(x.dtype, "real floating"):
        return x
    return xp.astype(x, xp.float64)


def asarray_like(x, like):
    """`x` (Python data, numpy array or tensor) in the namespace and on the device of `like`.

    An explicit copy when `x` lives elsewhere (host data for a GPU tensor, say): meant for setup and reset
    (env ids, per-env constants, a model's state), not for per-step data. Returns `x` itself when it is
    already an array of that kind on that device.
    """
    xp = namespace(like)
    if xp is np:
        return np.asarray(x)
    torch = sys.modules["torch"]
    if isinstance(x, torch.Tensor):
        return x if x.device == like.device else x.to(like.device)
    return torch.as_tensor(np.asarray(x), device=like.device)
